"""Zenoh session setup, key names and publisher helpers.

Embedded default (``mode = "peer"``, no ``connect``/``listen`` given): every process

* tries to listen on the well-known loopback endpoint ``tcp/127.0.0.1:<port>`` (default
  ``DEFAULT_PORT`` = 7457; failure to bind is tolerated: someone else holds it),
* also listens on an ephemeral loopback port ``tcp/127.0.0.1:0`` of its own,
* connects to ``tcp/127.0.0.1:<port>``, retrying forever in the background (every 0.1 s
  doubling up to 1 s),
* has multicast scouting off; gossip scouting (on by default) tells each peer the other
  peers' own endpoints, so they connect directly: a full mesh, no router.

Whichever process binds the well-known port first is only the rendezvous point. When it
dies, the others keep their direct links, and the next process to start (or the same one
restarted) binds the port and the rest reconnect to it within ~1 s, so a restart of any one
process recovers. A process started while nobody holds the port binds it itself.

Lab network: ``mode = "client"`` with ``connect = ["tcp/router:7447", ...]`` (zenohd routers,
deploy/), or ``mode = "peer"`` with explicit ``connect``/``listen`` endpoints; then exactly
those are used. ``common.zenoh_config`` names a JSON5 Zenoh config used as the base.

Opening a peer never blocks on the network beyond ~0.5 s (the connector keeps retrying in the
background); a client waits up to 10 s for a router, then open fails (ZError).
"""

from __future__ import annotations

import json
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

from propid.core.errors import PropidError

from .config import CommonConfig

#: Key suffixes under ``propid/<rig>/`` (docs/design.md).
RAW = "teleop/raw"
SAMPLE = "teleop/sample"
RECENT = "teleop/recent"  # queryable: the decimator's latest samples (a resuming segmenter)
TRUTH = "sim/truth"
STATE = "ident/state"
ESTIMATES = "ident/estimates"
EVENTS = "ident/events"
TASK = "ident/task"
HEALTH = "health"  # health/<process>
ALIVE = "alive"  # alive/<process> (liveliness tokens)

_RETRY = {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}


def key(rig: str, suffix: str) -> str:
    """``propid/<rig>/<suffix>``, e.g. ``key("rig1", RAW)`` → ``propid/rig1/teleop/raw``."""
    return f"propid/{rig}/{suffix.strip('/')}"


def prefix(rig: str) -> str:
    """``propid/<rig>``: the rig's key prefix (``prefix(rig) + "/**"`` matches all of it)."""
    return f"propid/{rig}"


def suffix_of(rig: str, key_expr: str | zenoh.KeyExpr) -> str:
    """Inverse of :func:`key`: the suffix of ``key_expr`` under the rig (or the whole key)."""
    k = str(key_expr)
    p = prefix(rig) + "/"
    return k[len(p) :] if k.startswith(p) else k


def loopback_endpoint(port: int) -> str:
    """The well-known loopback locator of the embedded default."""
    return f"tcp/127.0.0.1:{port}"


def zenoh_settings(common: CommonConfig) -> dict[str, Any]:
    """The Zenoh config entries (path → value) propid sets for ``common``.

    Exposed for tests and ``propid status --verbose``; :func:`zenoh_config` applies them.
    """
    s: dict[str, Any] = {
        "mode": common.mode,
        "scouting/multicast/enabled": common.multicast_scouting,
    }
    well_known = loopback_endpoint(common.port)
    if common.mode == "peer":
        embedded = not common.connect and not common.listen
        listen = [well_known, "tcp/127.0.0.1:0"] if embedded else list(common.listen)
        connect = [well_known] if embedded else list(common.connect)
        s["listen/endpoints"] = listen
        s["listen/exit_on_failure"] = not embedded
        s["listen/timeout_ms"] = 0
    else:
        connect = list(common.connect) or [well_known]
        if common.listen:
            s["listen/endpoints"] = list(common.listen)
    s["connect/endpoints"] = connect
    if common.mode == "peer":
        # retry forever in the background; never fail the open on a missing peer
        s["connect/timeout_ms"] = -1
        s["connect/exit_on_failure"] = False
        s["connect/retry"] = dict(_RETRY)
    else:
        # a client needs its router: wait up to 10 s at open, then fail with a clear error;
        # after an outage, redial it as a peer would (every 0.1 s doubling up to 1 s)
        s["connect/timeout_ms"] = 10_000
        s["connect/exit_on_failure"] = True
        s["connect/retry"] = dict(_RETRY)
    s.update(credential_settings(common))
    return s


def credential_settings(common: CommonConfig) -> dict[str, Any]:
    """The authentication entries for ``common``: user/password and the TLS files (this
    host's certificate both to connect and, in peer mode, to listen; mutual TLS)."""
    s: dict[str, Any] = {}
    if common.user:
        s["transport/auth/usrpwd/user"] = common.user
        s["transport/auth/usrpwd/password"] = str.__str__(common.password)
    if common.tls_ca:
        tls = "transport/link/tls/"
        s[tls + "root_ca_certificate"] = common.tls_ca
        s[tls + "connect_certificate"] = common.tls_cert
        s[tls + "connect_private_key"] = common.tls_key
        s[tls + "listen_certificate"] = common.tls_cert
        s[tls + "listen_private_key"] = common.tls_key
        s[tls + "enable_mtls"] = True
    return s


def zenoh_config(common: CommonConfig) -> zenoh.Config:
    """A ``zenoh.Config`` for ``common`` (based on ``common.zenoh_config`` if given)."""
    conf = zenoh.Config.from_file(common.zenoh_config) if common.zenoh_config else zenoh.Config()
    settings = zenoh_settings(common)
    if common.zenoh_config:
        # the file decides everything the user did not set explicitly
        explicit = {"mode", *credential_settings(common)}
        if common.connect:
            explicit |= {k for k in settings if k.startswith("connect/")}
        if common.listen:
            explicit |= {k for k in settings if k.startswith("listen/")}
        settings = {k: v for k, v in settings.items() if k in explicit}
    for path, value in settings.items():
        conf.insert_json5(path, json.dumps(value))
    return conf


def open_session(common: CommonConfig) -> zenoh.Session:
    """Open a session for ``common``; use it as a context manager (``with open_session(c) as
    s:``) or close it explicitly: an unclosed session can hang interpreter exit."""
    return zenoh.open(zenoh_config(common))


def declare_publisher(
    session: zenoh.Session,
    key_expr: str,
    *,
    lossless: bool = True,
    express: bool = False,
    priority: zenoh.Priority | None = None,
    block: bool | None = None,
) -> zenoh.Publisher:
    """A JSON publisher. ``lossless`` (default): reliable transport with congestion control
    BLOCK (a slow receiver slows the publisher; after ~5 s the transport is closed) for data
    that must not be lost. ``lossless=False``: best effort with DROP (health and the like).
    ``block=False`` keeps the reliable transport but drops, for the congested link only,
    what its full queue cannot take (see :data:`STREAM_QOS`)."""
    if block is None:
        block = lossless
    return session.declare_publisher(
        key_expr,
        encoding=zenoh.Encoding.APPLICATION_JSON,
        congestion_control=(
            zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        ),
        reliability=zenoh.Reliability.RELIABLE if lossless else zenoh.Reliability.BEST_EFFORT,
        express=express,
        priority=priority,
    )


#: Priority of each data stream. Every stream is reliable and DROPs on a congested link
#: (a stopped subscriber's full queue): with BLOCK, one stopped recorder would stall each
#: publisher — and through it every other subscriber of that key — for up to 5 s. What a
#: subscriber misses shows in its ``seq`` counts (health "degraded"). Small, rare messages a
#: user acts on (events, estimates) go first; the 10 kHz data before the per-sample state.
STREAM_QOS: dict[str, zenoh.Priority] = {
    RAW: zenoh.Priority.DATA_HIGH,
    SAMPLE: zenoh.Priority.DATA_HIGH,
    TRUTH: zenoh.Priority.DATA,
    STATE: zenoh.Priority.DATA,
    ESTIMATES: zenoh.Priority.INTERACTIVE_LOW,
    EVENTS: zenoh.Priority.INTERACTIVE_LOW,
}


def declare_stream_publisher(
    session: zenoh.Session, rig: str, suffix: str, *, block: bool = False
) -> zenoh.Publisher:
    """The publisher of data stream ``suffix`` (a key of :data:`STREAM_QOS`) on ``rig``:
    reliable, DROP on congestion (``block=True``: BLOCK, for runs that want back-pressure,
    e.g. the controller at speed "max"), the stream's priority."""
    return declare_publisher(
        session, key(rig, suffix), block=block, priority=STREAM_QOS.get(suffix)
    )


def wait_matching(
    publisher: zenoh.Publisher, timeout_s: float = 10.0, stop: threading.Event | None = None
) -> bool:
    """Wait until ``publisher`` has a matching subscriber (True) or ``timeout_s`` passes or
    ``stop`` is set (False). Polls every 10 ms on an Event, never from a callback."""
    tick = stop or threading.Event()
    deadline = time.monotonic() + timeout_s
    # the stub types matching_status as bool; zenoh 1.x returns a MatchingStatus
    status: Any = publisher.matching_status
    while not status.matching:
        if tick.is_set() or time.monotonic() > deadline:
            return False
        tick.wait(0.01)
        status = publisher.matching_status
    return True


class QueryError(PropidError):
    """A queryable answered with an error (its text is the message)."""


class Answerer:
    """A queryable answering with the current value from ``provider()`` (bytes, or None for
    "nothing yet" → an error reply), e.g. the segmenter's latest estimates.

    The Zenoh callback only enqueues the query; a thread of ours calls ``provider`` and
    replies (``with query: query.reply(...)``, so the final reply goes out), so a slow
    provider never stalls the session. ``stop()`` undeclares and joins.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key_expr: str,
        provider: Callable[[], bytes | None],
        maxsize: int = 256,
    ) -> None:
        self.key_expr = key_expr
        self._provider = provider
        self._q: queue.Queue[zenoh.Query] = queue.Queue(maxsize=maxsize)
        self.answered = 0
        self.dropped = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"answer-{key_expr}", daemon=True)
        self._thread.start()
        self._queryable: zenoh.Queryable | None = session.declare_queryable(
            key_expr, self._on_query
        )

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            self._q.put_nowait(query)
        except queue.Full:
            self.dropped += 1
            query.drop()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                query = self._q.get(timeout=0.1)
            except queue.Empty:
                continue
            with query:
                try:
                    value = self._provider()
                    if value is None:
                        query.reply_err(b'{"error": "no value yet"}')
                    else:
                        query.reply(self.key_expr, value, encoding=zenoh.Encoding.APPLICATION_JSON)
                    self.answered += 1
                except Exception as e:  # noqa: BLE001 - the asker gets the reason
                    query.reply_err(json.dumps({"error": str(e)}).encode())

    def stop(self) -> None:
        if self._queryable is not None:
            self._queryable.undeclare()
            self._queryable = None
        self._stop.set()
        self._thread.join(timeout=5)


def query(session: zenoh.Session, selector: str, timeout_s: float = 5.0) -> list[tuple[str, bytes]]:
    """``get`` on ``selector``: (key, payload) of every OK reply; an error reply raises
    QueryError with its payload (text)."""
    out: list[tuple[str, bytes]] = []
    for reply in session.get(selector, timeout=timeout_s):
        if reply.ok is not None:
            out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        elif reply.err is not None:
            raise QueryError(reply.err.payload.to_string())
    return out

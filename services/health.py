"""Per-process liveliness token and ~1 Hz health publisher (docs/design.md 'Health and liveness').

    with Health(session, rig, "decimator", snapshot, period_s=1.0):
        ...  # run the service

``snapshot()`` is called on the health thread and returns a :class:`Snapshot` (counts,
timing, last error, status) built from the service's own counters; keep it cheap and
thread-safe (reading ints and small dicts is fine). The token ``propid/<rig>/alive/<process>``
exists while the process runs (it vanishes within ~0.1 s of a crash on loopback); health goes
to ``propid/<rig>/health/<process>`` (best effort, DROP: health must never slow a service).
On stop a last report with status "stopping" is published.
"""

from __future__ import annotations

import logging
import math
import os
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import zenoh

from propid.core.stream.messages import Health as HealthMessage
from propid.core.stream.messages import MessageError, encode_health

from .session import ALIVE, HEALTH, declare_publisher, key

_log = logging.getLogger("propid.health")


@dataclass
class Snapshot:
    """What a service reports: counters, timing figures (names say the unit), status."""

    counts: dict[str, int] = field(default_factory=dict)
    timing: dict[str, float] = field(default_factory=dict)
    last_error: str = ""
    status: str = "ok"


def alive_key(rig: str, process: str) -> str:
    return key(rig, f"{ALIVE}/{process}")


def health_key(rig: str, process: str) -> str:
    return key(rig, f"{HEALTH}/{process}")


class Health:
    """Liveliness token + health publisher thread for one process."""

    def __init__(
        self,
        session: zenoh.Session,
        rig: str,
        process: str,
        snapshot: Callable[[], Snapshot],
        period_s: float = 1.0,
    ) -> None:
        self.session = session
        self.rig = rig
        self.process = process
        self.period_s = period_s
        self._snapshot = snapshot
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._token: zenoh.LivelinessToken | None = None
        self._pub: zenoh.Publisher | None = None
        self._seq = 0
        self._t0 = time.monotonic()
        self._host = socket.gethostname()
        self.published = 0

    def start(self) -> Health:
        self._pub = declare_publisher(
            self.session, health_key(self.rig, self.process), lossless=False
        )
        self._token = self.session.liveliness().declare_token(alive_key(self.rig, self.process))
        self._thread = threading.Thread(
            target=self._run, name=f"health-{self.process}", daemon=True
        )
        self._thread.start()
        return self

    def publish(self, status: str | None = None) -> None:
        """Publish one report now (the thread calls this every ``period_s``)."""
        if self._pub is None:
            return
        try:
            snap = self._snapshot()
        except Exception as e:  # noqa: BLE001 - a broken snapshot must not kill health
            snap = Snapshot(last_error=f"health snapshot failed: {e}", status="degraded")
        msg = HealthMessage(
            stamp_ns=time.time_ns(),
            seq=self._seq,
            process=self.process,
            pid=os.getpid(),
            uptime_s=time.monotonic() - self._t0,
            status=status or snap.status,
            counts={k: max(0, int(v)) for k, v in snap.counts.items()},
            timing={k: float(v) for k, v in snap.timing.items() if math.isfinite(v)},
            host=self._host,
            last_error=snap.last_error[:500],
        )
        try:
            self._pub.put(encode_health(msg))
            self._seq += 1
            self.published += 1
        except (MessageError, zenoh.ZError) as e:
            _log.warning("health publish failed: %s", e)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.publish()

    def stop(self) -> None:
        """Stop the thread, publish a final "stopping" report, undeclare token and publisher."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        if self._pub is not None:
            self.publish(status="stopping")
            self._pub.undeclare()
            self._pub = None
        if self._token is not None:
            self._token.undeclare()
            self._token = None

    def __enter__(self) -> Health:
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()


def list_alive(session: zenoh.Session, rig: str, timeout_s: float = 1.0) -> list[str]:
    """Names of the processes whose liveliness token ``alive/<process>`` exists (sorted)."""
    prefix = key(rig, ALIVE) + "/"
    names = set()
    for reply in session.liveliness().get(prefix + "*", timeout=timeout_s):
        if reply.ok is not None:
            names.add(str(reply.ok.key_expr)[len(prefix) :])
    return sorted(names)


def collect_health(
    session: zenoh.Session, rig: str, wait_s: float = 1.5, stop: threading.Event | None = None
) -> dict[str, HealthMessage]:
    """The latest health report of every process heard within ``wait_s`` (for ``propid
    status``); undecodable reports are skipped."""
    from propid.core.stream.messages import decode_health

    latest: dict[str, HealthMessage] = {}
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            h = decode_health(sample.payload.to_bytes())
        except MessageError:
            return
        with lock:
            latest[h.process] = h

    sub = session.declare_subscriber(key(rig, f"{HEALTH}/*"), on_sample)
    try:
        (stop or threading.Event()).wait(wait_s)
    finally:
        sub.undeclare()
    with lock:
        return dict(sorted(latest.items()))

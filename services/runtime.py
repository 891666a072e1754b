"""The shared shape of a propid service process.

* :func:`install_stop_signals` — SIGINT/SIGTERM set a stop event (a second one of the same
  kind falls back to the default action, so a hung shutdown can still be interrupted).
* :func:`setup_logging` — one stderr format for every process; Zenoh's own log routed through
  Python logging to stderr (:func:`route_zenoh_log`), benign self-connection noise at DEBUG.
* :class:`BadInput` — "report each kind of bad input once with a reason, count all".
* :class:`Inbox` — the only thing a Zenoh callback should do: copy the payload into a bounded
  queue (drops counted), never block; a worker thread drains it.
* :class:`LoopStats` — durations of work iterations → p50/p99/max for health.
* :class:`Worker` — a thread running ``fn`` until the stop event, recording a crash instead
  of dying silently.
* :class:`Supervisor` — each command its own OS process, restarted when it dies, all stopped
  with SIGTERM (then SIGKILL) on stop: the basis of ``propid up``.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import queue
import re
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from propid.services import allocator

if TYPE_CHECKING:
    from .health import Snapshot

_log = logging.getLogger("propid")
_zenoh_log_done = False
_stdout_saved = False  # sys.stdout writes to a copy of the original fd 1
_handler: logging.Handler | None = None


def setup_logging(
    level: str = "INFO",
    process: str = "propid",
    *,
    zenoh_level: str = "WARNING",
    route_zenoh: bool = False,
) -> logging.Logger:
    """Configure stderr logging ``<time> <process> <LEVEL> <message>``; returns the
    process's logger (``propid.<process>``). ``route_zenoh`` (the command-line entry point
    sets it; once per process): Zenoh's own log, which it can only write to stdout, goes
    through Python logging (logger ``zenoh``, at ``zenoh_level`` and above) to stderr instead
    (:func:`route_zenoh_log`), so stdout carries only the command's output."""
    global _handler
    root = logging.getLogger()
    if _handler is not None:
        root.removeHandler(_handler)
    _handler = logging.StreamHandler(sys.stderr)
    _handler.setFormatter(
        logging.Formatter(f"%(asctime)s {process} %(levelname)s %(message)s", "%H:%M:%S")
    )
    root.addHandler(_handler)
    root.setLevel(level.upper())
    if route_zenoh:
        logging.getLogger("zenoh").setLevel(zenoh_level.upper())
        route_zenoh_log(zenoh_level)
    return logging.getLogger(f"propid.{process}")


_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")
_ZENOH_LINE = re.compile(
    r"^\S+\s+(TRACE|DEBUG|INFO|WARN|ERROR)\s+(?:.*?ThreadId\(\d+\)\s+)?(\S+?):\s(.*)$"
)
_SOURCE_REF = re.compile(r" at /\S+\.rs:\d+\.?")
_ZENOH_LEVELS = {"TRACE": 5, "DEBUG": 10, "INFO": 20, "WARN": 30, "ERROR": 40}
#: Messages that are part of normal operation of the embedded default (a peer dialling itself
#: on the shared port, a peer that is not the port holder): logged at DEBUG only.
_ZENOH_BENIGN = (
    "CONNECTION_TO_SELF",
    "Attempt to establish transport to itself",
    "Address already in use",
    "Scouting delay elapsed before start conditions are met",
)
_RUST_FILTER = {"DEBUG": "debug", "INFO": "info", "WARNING": "warn", "ERROR": "error"}


def zenoh_record(line: str) -> tuple[int, str, str] | None:
    """One line of Zenoh's log → (logging level, target, message without colour codes and
    source paths); None when it is not a log line. Benign messages get DEBUG."""
    m = _ZENOH_LINE.match(_ANSI.sub("", line).rstrip())
    if m is None:
        return None
    level = _ZENOH_LEVELS[m.group(1)]
    msg = _SOURCE_REF.sub("", m.group(3))
    if any(b in msg for b in _ZENOH_BENIGN):
        level = logging.DEBUG
    return level, m.group(2), msg


def route_zenoh_log(level: str = "WARNING") -> bool:
    """Point file descriptor 1 (where Zenoh's Rust logger writes) at a pipe read by a thread
    that re-emits each line through logger ``zenoh``; ``sys.stdout`` keeps writing to the
    original stdout. Then start Zenoh's logger at ``level``. Once per process; False when
    already done or not possible (the log then stays off)."""
    global _zenoh_log_done, _stdout_saved
    if _zenoh_log_done or sys.stdout is not sys.__stdout__:
        return False  # done, or stdout is captured (a test running a command in-process)
    _zenoh_log_done = True
    try:
        import zenoh

        if sys.stdout is not None:
            sys.stdout.flush()
        saved = os.dup(1)
        r, w = os.pipe()
        os.dup2(w, 1)
        os.close(w)
        sys.stdout = open(saved, "w", buffering=1, encoding="utf-8", closefd=False)  # noqa: SIM115
        _stdout_saved = True
        threading.Thread(target=_forward_zenoh, args=(r,), name="zenoh-log", daemon=True).start()
        zenoh.init_log_from_env_or(_RUST_FILTER.get(level.upper(), "warn"))
    except Exception:  # noqa: BLE001 - logging must never stop a service
        return False
    return True


def _forward_zenoh(fd: int) -> None:
    log = logging.getLogger("zenoh")
    seen: dict[str, int] = {}
    with open(fd, encoding="utf-8", errors="replace") as f:
        for line in f:
            rec = zenoh_record(line)
            if rec is None:
                if line.strip():
                    log.info("%s", _ANSI.sub("", line).rstrip())
                continue
            level, target, msg = rec
            n = seen.get(msg, 0) + 1
            if len(seen) < 10_000:
                seen[msg] = n
            if n == 1 or str(n).rstrip("0") == "1":  # 1st, 10th, 100th ... of a repeat
                more = "" if n == 1 else f" ({n} times)"
                log.log(level, "%s: %s%s", target, msg, more)


def install_stop_signals(stop: threading.Event) -> Callable[[], None]:
    """SIGINT and SIGTERM set ``stop``; a repeat of the same signal gets the default action.

    Returns a function restoring the previous handlers. Outside the main thread (e.g. a
    service run in-process by a test) nothing is installed and the restore is a no-op.
    """
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous: dict[int, Any] = {}

    def handler(signum: int, _frame: object) -> None:
        if stop.is_set():
            signal.signal(signum, signal.SIG_DFL if signum != signal.SIGINT else previous[signum])
            signal.raise_signal(signum)
            return
        _log.info("received %s, stopping", signal.Signals(signum).name)
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, handler)

    def restore() -> None:
        for sig, h in previous.items():
            signal.signal(sig, h)

    return restore


class BadInput:
    """Counts bad inputs by kind; logs the first of each kind with its reason (and then at
    the 10th, 100th, ... so a flood stays visible without filling the log)."""

    def __init__(self, logger: logging.Logger | None = None) -> None:
        self.log = logger or _log
        self.counts: dict[str, int] = {}
        self.last_error = ""
        self._lock = threading.Lock()

    def report(self, kind: str, reason: str) -> None:
        with self._lock:
            n = self.counts.get(kind, 0) + 1
            self.counts[kind] = n
            self.last_error = f"{kind}: {reason}"[:500]
        if n == 1 or (n >= 10 and str(n).rstrip("0") == "1"):
            more = "" if n == 1 else f" ({n} so far)"
            self.log.warning("bad input [%s]%s: %s", kind, more, reason)

    @property
    def total(self) -> int:
        with self._lock:
            return sum(self.counts.values())

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)


#: Seconds between the trims after an oversized payload's (``InboxService.run``), and how
#: many: the transport frees the payload's buffers when it is done with them, which on a
#: busy machine can be seconds after its callback refused it.
_RETRIM_S = 0.5
_RETRIMS = 10


class LossMonitor:
    """Loss → "degraded": ``update(counters)`` (the cumulative loss counters by name, e.g.
    ``{"dropped": 3, "seq_gaps": 12}``, from each health snapshot) notes which grew. While
    any grew within the last ``hold_s`` s, ``degraded`` is True and ``reason`` says what was
    lost ("seq_gaps +12, dropped +3 in the last 4.0 s"). Each episode (losses with less than
    ``hold_s`` between them) logs one WARNING when it starts and one INFO line with the
    totals when it ends, whatever the rate of loss."""

    def __init__(
        self,
        logger: logging.Logger | None = None,
        hold_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.log = logger or _log
        self.hold_s = hold_s
        self._clock = clock
        self._prev: dict[str, int] = {}
        self._episode: dict[str, int] = {}
        self._start = 0.0
        self._last = -float("inf")
        self.episodes = 0
        self.reason = ""

    def update(self, counters: dict[str, int]) -> bool:
        """Note the counters; True while degraded."""
        now = self._clock()
        grew = {}
        for k, v in counters.items():
            d = int(v) - self._prev.get(k, 0)
            self._prev[k] = int(v)
            if d > 0:
                grew[k] = d
        if grew:
            if not self._episode:
                self.episodes += 1
                self._start = now
                what = ", ".join(f"{k} +{d}" for k, d in grew.items())
                self.log.warning("losing data: %s (status degraded)", what)
            for k, d in grew.items():
                self._episode[k] = self._episode.get(k, 0) + d
            self._last = now
        elif self._episode and now - self._last >= self.hold_s:
            what = ", ".join(f"{k} {d}" for k, d in self._episode.items())
            self.log.info("loss ended after %.1f s: %s in total", self._last - self._start, what)
            self._episode = {}
        if self._episode:
            what = ", ".join(f"{k} +{d}" for k, d in self._episode.items())
            self.reason = f"lost: {what} in the last {now - self._start:.1f} s"
        else:
            self.reason = ""
        return bool(self._episode)


@dataclass(frozen=True)
class Received:
    """One message from a subscription: key, payload bytes, local receive time (ns)."""

    key: str
    payload: bytes
    recv_ns: int


class Inbox:
    """A bounded queue fed by Zenoh callbacks (``session.declare_subscriber(k, inbox)``).

    The callback copies the payload and returns at once; when the queue is full the message
    is dropped and counted (``drops``) rather than blocking Zenoh's thread.
    """

    def __init__(self, maxsize: int = 10_000, max_bytes: int | None = None) -> None:
        from propid.core.stream.messages import MAX_PAYLOAD_BYTES

        self._q: queue.Queue[Received] = queue.Queue(maxsize=maxsize)
        self.max_bytes = MAX_PAYLOAD_BYTES if max_bytes is None else max_bytes
        self.received = 0
        self.drops = 0
        self.oversized = 0  # payloads over max_bytes: refused uncopied
        self.last_oversized = 0  # size of the latest (bytes)
        self.trim_due = False  # memory to give back after an oversized payload

    def __call__(self, sample: Any) -> None:
        try:
            payload = sample.payload
            n = len(payload) if hasattr(payload, "__len__") else 0
            if n > self.max_bytes:
                self.received += 1
                self.oversized += 1
                self.last_oversized = n
                self.trim_due = True
                return
            item = Received(str(sample.key_expr), payload.to_bytes(), time.time_ns())
            self._q.put_nowait(item)
            self.received += 1
        except queue.Full:
            self.drops += 1
        except Exception:  # noqa: BLE001 - never raise into Zenoh
            self.drops += 1

    def put(self, item: Received) -> None:
        """Enqueue directly (tests, in-process feeding); drops count as above."""
        try:
            self._q.put_nowait(item)
            self.received += 1
        except queue.Full:
            self.drops += 1

    def get(self, timeout: float = 0.1) -> Received | None:
        """The next message, or None after ``timeout`` s."""
        try:
            return self._q.get(timeout=timeout)
        except queue.Empty:
            return None

    def qsize(self) -> int:
        return self._q.qsize()


class PublishQueue:
    """Publishing off the caller's thread (the controller's real-time loop).

    ``offer(name, obj)`` puts ``(name, obj)`` in a bounded queue and returns at once; a thread
    encodes (``encoders[name](obj)``) and publishes (``publishers[name].put``). When the queue
    is full the offered message is dropped and counted (``dropped``), so the caller never waits
    for the network; with ``block=True`` (runs that want back-pressure, e.g. speed "max")
    ``offer`` waits for room instead. ``published``/``errors`` count per name; ``put_stats``
    times each put. ``close()`` publishes what is queued (at most ``drain_s``) and stops.

    ``hold_s`` > 0: when a publisher that had matching subscribers has none (e.g. the router
    is down), the thread holds its messages (they queue up, within ``maxsize``) for up to
    ``hold_s`` s until subscribers match again (and ``hold_grace_s`` more, so the others
    reconnect too), so a short outage delays data instead of losing it; ``held_s`` sums the
    time spent holding.
    """

    def __init__(
        self,
        publishers: dict[str, Any],
        encoders: dict[str, Callable[[Any], bytes]],
        maxsize: int = 1000,
        *,
        block: bool = False,
        hold_s: float = 0.0,
        name: str = "publish",
    ) -> None:
        self._pubs = publishers
        self.hold_s = hold_s
        self.hold_grace_s = 1.5
        self._matched: set[str] = set()
        self._closing = threading.Event()
        self.held_s = 0.0
        self._enc = encoders
        self._block = block
        self._q: queue.Queue[tuple[str, Any] | None] = queue.Queue(maxsize=maxsize)
        self.maxsize = maxsize
        self.offered = 0
        self.dropped = 0
        self.published: dict[str, int] = dict.fromkeys(publishers, 0)
        self.errors = 0
        self.last_error = ""
        self.high_water = 0
        self.put_stats = LoopStats()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def offer(self, name: str, obj: Any) -> bool:
        """Queue one message; False when it was dropped (queue full)."""
        self.offered += 1
        try:
            if self._block:
                self._q.put((name, obj))
            else:
                self._q.put_nowait((name, obj))
        except queue.Full:
            self.dropped += 1
            return False
        n = self._q.qsize()
        if n > self.high_water:
            self.high_water = n
        return True

    def qsize(self) -> int:
        return self._q.qsize()

    def _hold(self, name: str, pub: Any) -> None:
        """Wait (at most ``hold_s``) for a publisher that lost its subscribers to match again."""
        try:
            if pub.matching_status.matching:
                self._matched.add(name)
                return
        except Exception:  # noqa: BLE001 - no matching status: publish as is
            return
        if name not in self._matched:
            return
        t0 = time.monotonic()
        while not self._closing.is_set() and time.monotonic() - t0 < self.hold_s:
            if self._closing.wait(0.01):
                break
            if pub.matching_status.matching:
                # the first subscriber is back; give the others a moment to reconnect too
                self._closing.wait(
                    min(self.hold_grace_s, max(0.0, self.hold_s - (time.monotonic() - t0)))
                )
                break
        else:
            self._matched.discard(name)  # gave up: publish without waiting until matched again
        self.held_s += time.monotonic() - t0

    def _run(self) -> None:
        while (item := self._q.get()) is not None:
            name, obj = item
            if self.hold_s > 0:
                self._hold(name, self._pubs[name])
            t = time.perf_counter()
            try:
                self._pubs[name].put(self._enc[name](obj))
                self.published[name] += 1
            except Exception as e:  # noqa: BLE001 - encode or transport error: count, go on
                self.errors += 1
                self.last_error = f"publish {name}: {type(e).__name__}: {e}"[:300]
            self.put_stats.add(time.perf_counter() - t)

    def close(self, drain_s: float = 5.0) -> None:
        """Publish what is queued (up to ``drain_s`` s), then stop the thread."""
        if not self._thread.is_alive():
            return
        self._closing.set()
        with contextlib.suppress(queue.Full):
            self._q.put(None, timeout=drain_s)
        self._thread.join(timeout=drain_s)


class LoopStats:
    """Durations of the work done per message (or per loop), summarised for health."""

    def __init__(self, keep: int = 4096) -> None:
        self._d = np.zeros(keep)
        self._n = 0
        self._lock = threading.Lock()

    def add(self, seconds: float) -> None:
        with self._lock:
            self._d[self._n % len(self._d)] = seconds
            self._n += 1

    def summary(self, prefix: str = "work") -> dict[str, float]:
        """``{prefix}_ms_p50``, ``_p99``, ``_max`` over the last ``keep`` entries (empty if
        nothing was recorded)."""
        with self._lock:
            d = self._d[: min(self._n, len(self._d))].copy()
        if not len(d):
            return {}
        p50, p99 = np.percentile(d, [50, 99]) * 1e3
        return {
            f"{prefix}_ms_p50": float(p50),
            f"{prefix}_ms_p99": float(p99),
            f"{prefix}_ms_max": float(d.max() * 1e3),
        }


class Worker(threading.Thread):
    """Runs ``fn(stop)`` in a thread; an exception is logged, kept in ``error`` and sets
    ``stop`` so the service shuts down instead of running headless."""

    def __init__(self, name: str, fn: Callable[[threading.Event], None], stop: threading.Event):
        super().__init__(name=name, daemon=True)
        self._fn = fn
        self._stop_event = stop
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self._fn(self._stop_event)
        except BaseException as e:  # noqa: BLE001 - reported, then the service stops
            self.error = e
            _log.exception("worker %s crashed", self.name)
            self._stop_event.set()


@dataclass
class _Child:
    name: str
    argv: list[str]
    proc: Any = None
    starts: int = 0
    next_start: float = 0.0
    last_rc: int | None = None


class Supervisor:
    """Runs each command as its own OS process, restarts one that dies, stops all cleanly.

    ``Supervisor({"decimator": [sys.executable, "-m", "propid.services.cli", "decimator"],
    ...}).run(stop)`` (the basis of ``propid up``): children start in the given order; one
    that exits while ``stop`` is unset is restarted after ``backoff_s`` (doubling up to
    ``max_backoff_s`` while it keeps dying within ``stable_s`` of its start). On ``stop``
    every child gets SIGTERM (in reverse order), then SIGKILL after ``term_timeout_s``.
    Children share the supervisor's stdout/stderr unless ``output`` gives a file per name.
    ``restarts`` counts restarts per child; ``run`` returns when all are stopped.
    """

    def __init__(
        self,
        commands: dict[str, list[str]],
        *,
        env: dict[str, str] | None = None,
        backoff_s: float = 0.5,
        max_backoff_s: float = 10.0,
        stable_s: float = 10.0,
        term_timeout_s: float = 15.0,
        output: Callable[[str], Any] | None = None,
        log: logging.Logger | None = None,
    ) -> None:
        self.children = [_Child(n, list(a)) for n, a in commands.items()]
        self.env = env
        self.backoff_s = backoff_s
        self.max_backoff_s = max_backoff_s
        self.stable_s = stable_s
        self.term_timeout_s = term_timeout_s
        self.output = output
        self.log = log or _log
        self.restarts: dict[str, int] = {c.name: 0 for c in self.children}
        self._started_at: dict[str, float] = {}

    def _start(self, c: _Child) -> None:
        import subprocess

        out = self.output(c.name) if self.output else None
        if out is None and _zenoh_log_done and _stdout_saved:
            out_fd: Any = sys.stdout  # fd 1 is Zenoh's log pipe: the children get real stdout
        else:
            out_fd = out
        c.proc = subprocess.Popen(
            c.argv, env=self.env, stdin=subprocess.DEVNULL, stdout=out_fd, stderr=out
        )
        c.starts += 1
        self._started_at[c.name] = time.monotonic()
        self.log.info("started %s (pid %d)", c.name, c.proc.pid)

    def pids(self) -> dict[str, int | None]:
        return {
            c.name: (c.proc.pid if c.proc and c.proc.poll() is None else None)
            for c in self.children
        }

    def run(self, stop: threading.Event, poll_s: float = 0.1) -> dict[str, int | None]:
        """Supervise until ``stop``; the children's last exit codes."""
        try:
            for c in self.children:
                self._start(c)
            while not stop.wait(poll_s):
                now = time.monotonic()
                for c in self.children:
                    if c.proc is None:
                        if now >= c.next_start:
                            self._start(c)
                        continue
                    rc = c.proc.poll()
                    if rc is None:
                        continue
                    c.last_rc = rc
                    if self._finished(c, rc):  # done on purpose: not restarted
                        c.proc = None
                        c.next_start = math.inf
                        continue
                    up = now - self._started_at[c.name]
                    streak = 1 if up >= self.stable_s else c.starts
                    delay = min(self.max_backoff_s, self.backoff_s * 2 ** (streak - 1))
                    self.log.warning(
                        "%s exited (%s) after %.1f s; restarting in %.1f s", c.name, rc, up, delay
                    )
                    self.restarts[c.name] += 1
                    if up >= self.stable_s:
                        c.starts = 0
                    c.proc = None
                    c.next_start = now + delay
        finally:
            self._stop_all()
        return {c.name: c.last_rc for c in self.children}

    def _finished(self, c: Any, rc: int) -> bool:
        """A child that exited with ``rc`` is done and must not be restarted (none is,
        here; a finite run overrides this)."""
        return False

    def _stop_all(self) -> None:
        import signal as _signal
        import subprocess

        alive = [c for c in reversed(self.children) if c.proc is not None and c.proc.poll() is None]
        for c in alive:
            c.proc.send_signal(_signal.SIGTERM)
        deadline = time.monotonic() + self.term_timeout_s
        for c in alive:
            try:
                c.last_rc = c.proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.log.warning("%s did not stop in %.0f s: killing", c.name, self.term_timeout_s)
                c.proc.kill()
                c.last_rc = c.proc.wait(5)
        for c in self.children:
            if c.proc is not None and c.last_rc is None:
                c.last_rc = c.proc.poll()


class InboxService:
    """The shared shape of a service fed by one subscription through an :class:`Inbox`:
    subclasses set ``self.inbox`` and ``self._sub`` (the subscriber) and define
    ``handle(payload)``; ``after(item)`` runs after each wait (``item`` None after an idle
    0.1 s) and ``finish()`` once the queue is drained at stop."""

    inbox: Inbox
    _sub: Any

    def handle(self, payload: bytes) -> None:  # pragma: no cover - subclasses define it
        raise NotImplementedError

    def after(self, item: Received | None) -> None:
        """Hook after each inbox wait (nothing by default)."""

    def finish(self) -> None:
        """Hook once the queue is drained at stop (nothing by default)."""

    def guarded(self, payload: bytes) -> None:
        """``handle(payload)`` behind the last-resort guard: an exception it lets out (a bug
        or an input nothing upstream refused) is counted as ``handler_error`` and reported
        (first of a kind, then at 10, 100, ...) with the traceback at DEBUG; the process
        keeps running."""
        try:
            self.handle(payload)
        except Exception as e:  # noqa: BLE001 - no input may take the process down
            bad: BadInput = self.bad  # type: ignore[attr-defined]
            bad.report("handler_error", f"{type(e).__name__}: {e}"[:300])
            _log.debug("handler error", exc_info=True)

    def run(self, stop: threading.Event) -> None:
        """Worker loop: drain the inbox until ``stop``; then unsubscribe and handle what is
        still queued, so nothing received is lost."""
        seen_oversized = 0
        # the transport frees a refused payload's buffer only after its callback returns,
        # which can be after the trim below: trim again every _RETRIM_S, _RETRIMS times
        retrim_at: float | None = None
        retrims = 0
        while not stop.is_set():
            item = self.inbox.get(timeout=0.1)
            if item is not None:
                self.guarded(item.payload)
            if retrim_at is not None and time.monotonic() >= retrim_at:
                retrims -= 1
                retrim_at = time.monotonic() + _RETRIM_S if retrims > 0 else None
                allocator.trim()
            if self.inbox.trim_due:  # refused unread; give the transport's buffers back
                self.inbox.trim_due = False
                retrim_at, retrims = time.monotonic() + _RETRIM_S, _RETRIMS
                n, seen_oversized = self.inbox.oversized - seen_oversized, self.inbox.oversized
                bad: BadInput = self.bad  # type: ignore[attr-defined]
                for _ in range(n):
                    bad.report(
                        "oversized",
                        f"payload of {self.inbox.last_oversized} bytes exceeds the "
                        f"{self.inbox.max_bytes}-byte limit (refused unread)",
                    )
                allocator.trim()
            self.after(item)
        self._unsubscribe()
        while (item := self.inbox.get(timeout=0)) is not None:
            self.guarded(item.payload)
        self.finish()

    def inbox_counts(self) -> dict[str, int]:
        """``received``, ``dropped`` and ``queued`` of the inbox, for health."""
        return {
            "received": self.inbox.received,
            "dropped": self.inbox.drops,
            "queued": self.inbox.qsize(),
        }

    def inbox_snapshot(
        self, counts: dict[str, Any], unit: str, losses: dict[str, int] | None = None
    ) -> Snapshot:
        """Health snapshot (services/health.py ``Snapshot``): the inbox counts, then
        ``counts`` and the bad-input counts; loop timing per ``unit``; "degraded" with the
        reason while the inbox drops, publications fail, the handler fails or a counter of
        ``losses`` (e.g. seq gaps) grows, and for a few seconds after (:class:`LossMonitor`).
        Subclasses hold ``bad`` (BadInput), ``loop`` (LoopStats) and ``publish_errors``."""
        from .health import Snapshot  # health imports zenoh: only when used

        bad: BadInput = self.bad  # type: ignore[attr-defined]
        monitor = self.__dict__.get("losses")
        if monitor is None:
            monitor = self.__dict__["losses"] = LossMonitor(bad.log)
        bad_counts = bad.snapshot()
        lost = {
            "dropped": self.inbox.drops,
            "publish_errors": self.publish_errors,  # type: ignore[attr-defined]
            "handler_error": bad_counts.get("handler_error", 0),
            **(losses or {}),
        }
        degraded = monitor.update(lost)
        return Snapshot(
            counts={**self.inbox_counts(), **counts, **bad_counts},
            timing=self.loop.summary(unit),  # type: ignore[attr-defined]
            last_error=monitor.reason or bad.last_error,
            status="degraded" if degraded else "ok",
        )

    def _unsubscribe(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
            self._sub = None

"""Real-time pacing of the 10 kHz control loop (clocks live here, never in core/).

Modes (``PacingConfig.mode``):

- ``"spin"`` — the real-time scheme: absolute deadlines ``t0 + k·period`` on the
  monotonic ``perf_counter_ns`` clock; while the next deadline is more than ``spin_ns`` away
  the loop sleeps (``time.sleep`` of the time left minus ``spin_ns``, which absorbs the OS's
  wake-up slack), then it spins on the clock until the deadline. At 10 kHz the gap after a
  step (~90 µs) is below the default ``spin_ns``, so it spins; at lower rates it sleeps most
  of the period. Lateness stays at the clock-read granularity unless the OS preempts us.
- ``"sleep"`` — the baseline: ``time.sleep(deadline − now)`` with the same absolute
  deadlines; Linux sleeps at least the timer slack (~50 µs) and wakes late.
- ``"max"`` — no waiting: simulation as fast as the CPU goes.

On a loaded machine a spinning CFS task is preempted for whole time slices (ms), so the
scheme can also run the loop thread ``SCHED_FIFO`` (``rt_priority`` > 0, needs
CAP_SYS_NICE) with a 1 µs timer slack: the sleep part of each period (≥ 30 µs at 10 kHz with
the 60 µs default margin) keeps it under the kernel's RT throttling (95 %), which a pure
spin at FIFO priority hits (a 50 ms stall each second). What was applied or refused is in
``Pacer.realtime``.

``speed`` K divides the period (``--speed K``: K × real time). A step that starts more than
``resync_ns`` late (e.g. the process was stopped) re-anchors the schedule instead of
bursting to catch up; it is counted in ``resyncs``. ``overruns`` counts steps that started
more than one period late.

    pacer = Pacer(PacingConfig(mode="spin"))
    pacer.start()
    while running:
        pacer.wait()          # returns this step's lateness in ns
        trial.step()
    print(pacer.stats.snapshot())   # rate_hz, lateness_us_p50/p99/max, overruns, ...
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import os
import time
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal, Protocol

from propid.core.errors import ConfigError


class Clock(Protocol):
    """Monotonic clock in integer ns with a sleep; injected so tests use a fake."""

    def now_ns(self) -> int: ...

    def sleep_ns(self, ns: int) -> None: ...


class SystemClock:
    """``time.perf_counter_ns`` and ``time.sleep``."""

    now_ns = staticmethod(time.perf_counter_ns)

    @staticmethod
    def sleep_ns(ns: int) -> None:
        time.sleep(ns * 1e-9)


_PR_SET_TIMERSLACK, _PR_GET_TIMERSLACK = 29, 30


def _prctl(option: int, value: int = 0) -> int:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return int(libc.prctl(option, value, 0, 0, 0))
    except (OSError, AttributeError):
        return -1


@dataclass
class RealtimeState:
    """What :func:`enter_realtime` changed, so :func:`leave_realtime` can undo it."""

    policy: int | None = None
    priority: int = 0
    timer_slack_ns: int = -1
    applied: list[str] = field(default_factory=list)
    refused: list[str] = field(default_factory=list)


def enter_realtime(priority: int, timer_slack_ns: int) -> RealtimeState:
    """Optionally run this thread SCHED_FIFO at ``priority`` (> 0; needs CAP_SYS_NICE) and
    set its timer slack (Linux prctl; shortens nanosleep overshoot). Failures are recorded,
    never raised: pacing then degrades, it does not stop."""
    st = RealtimeState()
    if timer_slack_ns > 0:
        old = _prctl(_PR_GET_TIMERSLACK)
        if old >= 0 and _prctl(_PR_SET_TIMERSLACK, timer_slack_ns) == 0:
            st.timer_slack_ns = old
            st.applied.append(f"timer_slack_ns={timer_slack_ns}")
        else:
            st.refused.append("timer_slack_ns")
    if priority > 0 and hasattr(os, "sched_setscheduler"):
        try:
            st.policy = os.sched_getscheduler(0)
            st.priority = os.sched_getparam(0).sched_priority
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            st.applied.append(f"SCHED_FIFO:{priority}")
        except OSError as e:
            st.policy = None
            st.refused.append(f"SCHED_FIFO ({e.strerror})")
    return st


def leave_realtime(st: RealtimeState) -> None:
    """Undo :func:`enter_realtime`."""
    if st.policy is not None:
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, st.policy, os.sched_param(st.priority))
        st.policy = None
    if st.timer_slack_ns > 0:
        _prctl(_PR_SET_TIMERSLACK, st.timer_slack_ns)
        st.timer_slack_ns = -1


@dataclass(frozen=True)
class PacingConfig:
    """Pacing mode, nominal period (ns, 100 000 = 10 kHz), speed factor K, the spin margin
    before each deadline (ns) and the lateness beyond which the schedule re-anchors (ns)."""

    mode: Literal["spin", "sleep", "max"] = "spin"
    period_ns: int = 100_000
    speed: float = 1.0
    spin_ns: int = 60_000
    resync_ns: int = 20_000_000
    rt_priority: int = 0
    timer_slack_ns: int = 1_000

    def __post_init__(self) -> None:
        if self.mode not in ("spin", "sleep", "max"):
            raise ConfigError("pacing.mode", "one of 'spin', 'sleep', 'max'", self.mode)
        if not isinstance(self.period_ns, int) or self.period_ns <= 0:
            raise ConfigError("pacing.period_ns", "an integer > 0 (ns)", self.period_ns)
        if not (isinstance(self.speed, (int, float)) and math.isfinite(self.speed)):
            raise ConfigError("pacing.speed", "a finite number > 0", self.speed)
        if self.speed <= 0:
            raise ConfigError("pacing.speed", "a finite number > 0", self.speed)
        if not isinstance(self.rt_priority, int) or not 0 <= self.rt_priority <= 99:
            raise ConfigError("pacing.rt_priority", "an integer 0..99 (0 = no SCHED_FIFO)", 0)
        for key in ("spin_ns", "resync_ns", "timer_slack_ns"):
            v = getattr(self, key)
            if not isinstance(v, int) or v < 0:
                raise ConfigError(f"pacing.{key}", "an integer >= 0 (ns)", v)


class PacingStats:
    """Lateness of every step since the last snapshot, and counters."""

    def __init__(self) -> None:
        self.lateness = array("q")
        self.steps = 0
        self.overruns = 0
        self.resyncs = 0
        self.t0_ns: int | None = None

    def snapshot(self, now_ns: int, reset: bool = True) -> dict[str, float]:
        """rate_hz over the interval, lateness percentiles (µs), counts."""
        lat = sorted(self.lateness)
        n = len(lat)
        elapsed = (now_ns - self.t0_ns) if self.t0_ns is not None else 0

        def pct(q: float) -> float:
            return lat[min(n - 1, int(math.ceil(q * n)) - 1)] / 1e3 if n else 0.0

        out = {
            "steps": float(self.steps),
            "rate_hz": self.steps / (elapsed * 1e-9) if elapsed > 0 else 0.0,
            "lateness_us_p50": pct(0.50),
            "lateness_us_p99": pct(0.99),
            "lateness_us_max": lat[-1] / 1e3 if n else 0.0,
            "overruns": float(self.overruns),
            "resyncs": float(self.resyncs),
        }
        if reset:
            self.lateness = array("q")
            self.steps = self.overruns = self.resyncs = 0
            self.t0_ns = now_ns
        return out


class Pacer:
    """Absolute-deadline pacer; see the module docstring."""

    def __init__(self, config: PacingConfig | None = None, clock: Clock | None = None) -> None:
        self.config = config if config is not None else PacingConfig()
        self.clock: Clock = clock if clock is not None else SystemClock()
        self.period_ns = max(1, round(self.config.period_ns / self.config.speed))
        self.stats = PacingStats()
        self.realtime: RealtimeState | None = None
        self.realtime_report: list[str] = []  # what start() applied / was refused
        self._next: int | None = None

    def close(self) -> None:
        """Restore the scheduling policy and timer slack changed by :meth:`start`."""
        if self.realtime is not None:
            leave_realtime(self.realtime)
            self.realtime = None

    def __enter__(self) -> Pacer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        """Anchor the schedule (the first step is due now); in spin mode on the system clock,
        apply ``rt_priority`` / ``timer_slack_ns`` (undone by :meth:`close`)."""
        c = self.config
        if c.mode == "spin" and isinstance(self.clock, SystemClock) and self.realtime is None:
            self.realtime = enter_realtime(c.rt_priority, c.timer_slack_ns)
            self.realtime_report = self.realtime.applied + [
                f"refused {r}" for r in self.realtime.refused
            ]
        now = self.clock.now_ns()
        self._next = now
        self.stats = PacingStats()
        self.stats.t0_ns = now

    def wait(self) -> int:
        """Return when the next step is due; its lateness (ns, ≥ 0 except rounding)."""
        if self._next is None:
            self.start()
        assert self._next is not None
        clock = self.clock
        mode = self.config.mode
        deadline = self._next
        if mode == "max":
            now = clock.now_ns()
        elif mode == "spin":
            now = clock.now_ns()
            left = deadline - now
            if left > self.config.spin_ns:
                clock.sleep_ns(left - self.config.spin_ns)
                now = clock.now_ns()
            now_ns = clock.now_ns
            while now < deadline:
                now = now_ns()
        else:  # sleep baseline
            now = clock.now_ns()
            if deadline > now:
                clock.sleep_ns(deadline - now)
                now = clock.now_ns()
        late = now - deadline if mode != "max" else 0
        st = self.stats
        st.steps += 1
        if mode != "max":
            st.lateness.append(late)
            if late > self.period_ns:
                st.overruns += 1
        if late > self.config.resync_ns:
            st.resyncs += 1
            self._next = now + self.period_ns
        else:
            self._next = deadline + self.period_ns
        return late


def run_paced(
    step: Callable[[], object],
    pacer: Pacer,
    n_steps: int,
    stop: Callable[[], bool] | None = None,
) -> dict[str, float]:
    """Run ``step`` ``n_steps`` times under ``pacer`` (or until ``stop()``); the stats."""
    try:
        pacer.start()
        wait = pacer.wait
        for i in range(n_steps):
            if stop is not None and i % 1000 == 0 and stop():
                break
            wait()
            step()
        return pacer.stats.snapshot(pacer.clock.now_ns())
    finally:
        pacer.close()

"""Pacing logic against an injected fake clock (no real time, no timed assertions)."""

from __future__ import annotations

import pytest

from propid.core.errors import ConfigError
from propid.services.pacing import Pacer, PacingConfig, run_paced


class FakeClock:
    """Each clock read costs ``read_ns``; a sleep lasts what was asked plus ``slack_ns``."""

    def __init__(self, read_ns: int = 50, slack_ns: int = 60_000) -> None:
        self.t = 1_000_000_000
        self.read_ns = read_ns
        self.slack_ns = slack_ns
        self.sleeps: list[int] = []

    def now_ns(self) -> int:
        self.t += self.read_ns
        return self.t

    def sleep_ns(self, ns: int) -> None:
        self.sleeps.append(ns)
        self.t += ns + self.slack_ns

    def work(self, ns: int) -> None:
        self.t += ns


def _run(mode: str, clock: FakeClock, n: int = 1000, step_ns: int = 8_000, **kw) -> dict:
    pacer = Pacer(PacingConfig(mode=mode, **kw), clock)
    return run_paced(lambda: clock.work(step_ns), pacer, n)


def test_spin_meets_every_deadline_at_10khz() -> None:
    clock = FakeClock(slack_ns=30_000)  # nanosleep overshoot with a 1 µs timer slack
    t0 = clock.t
    stats = _run("spin", clock)
    # each 92 µs gap: sleep all but the 60 µs margin, wake 30 µs early, spin to the deadline
    assert len(clock.sleeps) == 999
    assert all(s == pytest.approx(92_000 - 60_000, abs=300) for s in clock.sleeps)
    assert stats["lateness_us_max"] < 0.2  # at most two clock reads
    assert stats["overruns"] == 0
    # absolute schedule, no drift: 1000 steps end just after t0 + 999 periods + one step
    assert clock.t - t0 == pytest.approx(999 * 100_000 + 8_000, abs=500)
    assert stats["rate_hz"] == pytest.approx(10_000, rel=1e-3)


def test_spin_with_the_os_default_slack_is_late_by_the_excess() -> None:
    clock = FakeClock(slack_ns=70_000)  # wakes 10 µs after the deadline
    stats = _run("spin", clock)
    assert stats["lateness_us_p50"] == pytest.approx(10.05, abs=0.1)


def test_pacer_on_a_fake_clock_changes_no_scheduling() -> None:
    pacer = Pacer(PacingConfig(rt_priority=10), FakeClock())
    pacer.start()
    assert pacer.realtime is None and pacer.realtime_report == []
    pacer.close()


def test_spin_sleeps_the_long_part_of_slow_periods() -> None:
    clock = FakeClock(slack_ns=50_000)
    stats = _run("spin", clock, n=50, period_ns=10_000_000)  # 100 Hz
    assert len(clock.sleeps) == 49
    assert all(s == pytest.approx(10_000_000 - 8_000 - 60_000, abs=500) for s in clock.sleeps)
    assert stats["lateness_us_max"] < 0.2  # slack absorbed by the spin margin


def test_sleep_baseline_is_late_by_the_os_slack() -> None:
    clock = FakeClock(slack_ns=60_000)
    stats = _run("sleep", clock)
    assert stats["lateness_us_p50"] == pytest.approx(60.05, abs=0.1)
    assert stats["rate_hz"] == pytest.approx(10_000, rel=1e-3)  # absolute deadlines


def test_sleep_baseline_overruns_when_slack_exceeds_the_period() -> None:
    clock = FakeClock(slack_ns=150_000)
    stats = _run("sleep", clock)
    # every sleep wakes more than a period late; the next step, already due, catches up
    assert stats["overruns"] >= 450
    assert stats["lateness_us_p99"] > 100
    assert stats["rate_hz"] == pytest.approx(10_000, rel=1e-2)


def test_max_mode_never_waits_and_speed_divides_the_period() -> None:
    clock = FakeClock()
    t0 = clock.t
    stats = _run("max", clock)
    assert clock.sleeps == [] and clock.t - t0 < 1000 * 8_200
    assert stats["steps"] == 1000
    assert Pacer(PacingConfig(speed=4.0), FakeClock()).period_ns == 25_000
    clock = FakeClock()
    assert _run("spin", clock, speed=2.0)["rate_hz"] == pytest.approx(20_000, rel=1e-3)


def test_long_stall_resyncs_instead_of_bursting() -> None:
    clock = FakeClock()
    pacer = Pacer(PacingConfig(mode="spin", resync_ns=5_000_000), clock)
    pacer.start()
    for _ in range(10):
        pacer.wait()
    clock.work(50_000_000)  # the process was stopped for 50 ms
    late = pacer.wait()
    assert late > 49_000_000
    assert pacer.stats.resyncs == 1 and pacer.stats.overruns == 1
    assert pacer.wait() < 1_000  # next step one period after the late one, on time


def test_snapshot_resets() -> None:
    clock = FakeClock()
    pacer = Pacer(PacingConfig(), clock)
    pacer.start()
    for _ in range(100):
        pacer.wait()
    s = pacer.stats.snapshot(clock.now_ns())
    assert s["steps"] == 100
    assert pacer.stats.snapshot(clock.now_ns())["steps"] == 0


def test_stop_ends_the_loop() -> None:
    clock = FakeClock()
    calls = []
    stats = run_paced(
        lambda: calls.append(1),
        Pacer(PacingConfig(), clock),
        10_000,
        stop=lambda: len(calls) >= 2000,
    )
    assert stats["steps"] == 2000


@pytest.mark.parametrize(
    "kw, key",
    [
        ({"mode": "busy"}, "pacing.mode"),
        ({"period_ns": 0}, "pacing.period_ns"),
        ({"speed": 0.0}, "pacing.speed"),
        ({"spin_ns": -1}, "pacing.spin_ns"),
        ({"rt_priority": 100}, "pacing.rt_priority"),
    ],
)
def test_bad_config(kw: dict, key: str) -> None:
    with pytest.raises(ConfigError) as e:
        PacingConfig(**kw)
    assert e.value.key == key


def test_timer_slack_is_applied_and_restored() -> None:
    from propid.services import pacing

    before = pacing._prctl(pacing._PR_GET_TIMERSLACK)
    st = pacing.enter_realtime(0, 2_000)  # priority 0: no scheduler change
    try:
        assert st.policy is None
        if before >= 0:  # Linux
            assert st.applied == ["timer_slack_ns=2000"]
            assert pacing._prctl(pacing._PR_GET_TIMERSLACK) == 2_000
    finally:
        pacing.leave_realtime(st)
    assert pacing._prctl(pacing._PR_GET_TIMERSLACK) == before

"""core/stream/trials.py: trial splitting that loss, restarts and forged samples cannot fool."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from propid.core.errors import ConfigError
from propid.core.stream.trials import Split, TrialSplitter, split_trials

MS = 1_000_000


@dataclass(frozen=True)
class S:
    stamp_ns: int


def _run(start_ms: int, n: int, seq0: int) -> list[tuple[S, int]]:
    """``n`` samples at 20 ms spacing from ``start_ms``, seq from ``seq0``."""
    return [(S((start_ms + 20 * i) * MS), seq0 + i) for i in range(n)]


def _steps(sp: TrialSplitter, stream: list[tuple[S, int]]) -> list[Split]:
    return [sp.step(s, q) for s, q in stream]


def _fed(splits: list[Split]) -> list[S]:
    return [s for sp in splits for s in sp.feed]


def test_first_sample_starts_trial_zero_and_a_pause_the_next_after_confirm() -> None:
    sp = TrialSplitter(500 * MS, confirm=5)
    stream = _run(0, 10, 0) + _run(2000, 8, 10)  # the controller's pause: seq keeps counting
    out = _steps(sp, stream)
    assert out[0].new_trial and out[0].reason == "first sample"
    assert [o.new_trial for o in out].count(True) == 2
    assert out[14].new_trial and "paused" in out[14].reason  # the 5th sample after the pause
    assert [len(o.feed) for o in out[10:14]] == [0, 0, 0, 0]  # held, then fed at once
    assert _fed(out) == [s for s, _ in stream]  # nothing lost, order kept
    assert sp.trial == 1


def test_gap_exactly_at_threshold_is_not_a_jump() -> None:
    sp = TrialSplitter(100, confirm=1)
    out = [sp.step(S(t)) for t in (0, 100, 201)]
    assert [o.new_trial for o in out] == [True, False, True]


def test_loss_that_seq_agrees_with_is_not_a_new_trial() -> None:
    """The decimator stalled 10 s: its seq advanced over the source time it missed."""
    sp = TrialSplitter(500 * MS, confirm=25)
    stream = _run(0, 50, 0) + _run(1000 + 10_000, 60, 50 + 500)
    out = _steps(sp, stream)
    assert [o.new_trial for o in out].count(True) == 1 and sp.trial == 0
    missing = [o.missing for o in out if o.missing]
    assert missing == [500] and _fed(out) == [s for s, _ in stream]


def test_restarted_decimator_mid_trial_is_the_same_trial() -> None:
    sp = TrialSplitter(500 * MS, confirm=25)
    stream = _run(0, 100, 0) + _run(2000 + 1500, 60, 0)  # seq back to 0, stamps 1.5 s on
    out = _steps(sp, stream)
    assert sp.trial == 0
    assert [o.reason for o in out if o.reason][1].startswith("publisher restarted")
    assert sum(o.missing for o in out) == (3500 - 1980) // 20 - 1  # by stamps


def test_restarted_source_clock_starts_a_trial() -> None:
    sp = TrialSplitter(500 * MS, confirm=3)
    out = _steps(sp, _run(60_000, 10, 0) + _run(0, 5, 10))
    assert sp.trial == 1
    assert [o.new_trial for o in out] == [True] + [False] * 11 + [True, False, False]
    assert out[12].reason == "source clock restarted"


@pytest.mark.parametrize("burst", [True, False])
def test_twenty_forged_samples_never_split_a_trial(burst: bool) -> None:
    sp = TrialSplitter(500 * MS, confirm=25)
    real = _run(0, 200, 0)
    forged = _run(10**9, 20, 7)  # 11.6 days ahead, continuing one another
    if burst:
        stream = real[:100] + forged + real[100:]
    else:
        stream = real[:100] + [x for pair in zip(forged, real[100:120], strict=True) for x in pair]
        stream += real[120:]
    out = _steps(sp, stream)
    assert sp.trial == 0 and [o.new_trial for o in out].count(True) == 1
    assert _fed(out) == [s for s, _ in real]  # the forged ones are never fed
    assert sum(o.outliers for o in out) == 20
    assert sum(o.missing for o in out) == 0


def test_backward_and_bad_stamps_are_fed_for_the_segmenter_to_reject() -> None:
    sp = TrialSplitter(1000)
    assert sp.step(S(10_000)).new_trial
    o = sp.step(S(9_500))  # out of order within the gap: fed, rejected downstream
    assert o.feed and not o.new_trial
    assert sp.step(S(True)).feed == [S(True)]  # type: ignore[arg-type]
    assert not sp.step(S(10_500)).new_trial


def test_split_trials_groups_in_order() -> None:
    samples = [s for s, _ in _run(0, 30, 0) + _run(5000, 30, 30)]
    groups = list(split_trials(samples, 500 * MS))
    assert [len(g) for g in groups] == [30, 30]
    assert list(split_trials([], 1)) == []


def test_config_checked() -> None:
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ConfigError, match="trial_gap"):
            TrialSplitter(bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="trial_confirm"):
        TrialSplitter(1000, confirm=0)


def test_a_stream_that_ends_after_a_jump_settles_what_it_holds() -> None:
    """The stream stopped 10 samples after a jump (fewer than ``confirm``): a loss the seq
    agrees with is fed as the trial's, with its missing count; anything else is stray."""
    sp = TrialSplitter(500 * MS, confirm=25)
    tail = _run(1000 + 10_000, 10, 50 + 500)
    out = _steps(sp, _run(0, 50, 0) + tail)
    assert sp.held == 10 and _fed(out[50:]) == []
    settled = sp.settle()
    assert settled.feed == [s for s, _ in tail] and settled.missing == 500
    assert not settled.new_trial and sp.held == 0 and sp.trial == 0
    assert sp.settle() == Split()  # nothing held: nothing to do
    # a pause the seq does not follow is not confirmed by 10 samples: stray
    sp = TrialSplitter(500 * MS, confirm=25)
    _steps(sp, _run(0, 50, 0) + _run(3000, 10, 50))
    settled = sp.settle()
    assert settled.outliers == 10 and settled.feed == [] and not settled.new_trial
    assert sp.held == 0 and sp.trial == 0
    nxt = sp.step(S(3200 * MS), 60)  # the stream goes on: the reference is unchanged
    assert nxt.new_trial is False and nxt.feed == [] and sp.held == 1


def test_split_trials_keeps_a_loss_at_the_streams_end() -> None:
    stream = _run(0, 50, 0) + _run(1000 + 10_000, 10, 50 + 500)
    samples = [s for s, _ in stream]
    assert list(split_trials(samples, 500 * MS, [q for _, q in stream])) == [samples]

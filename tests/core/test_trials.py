"""core/trials.py: trial splitting by forward stamp gaps."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from propid.core.errors import ConfigError
from propid.core.stream.trials import TrialSplitter, split_trials


@dataclass(frozen=True)
class S:
    stamp_ns: int


def _stamps(*runs: tuple[int, int]) -> list[S]:
    """Runs (start_ms, count) at 20 ms spacing."""
    return [S(int((start + 20 * i) * 1e6)) for start, n in runs for i in range(n)]


def test_first_sample_starts_trial_zero_and_gaps_start_the_next() -> None:
    sp = TrialSplitter(500_000_000)
    assert sp.trial == -1
    flags = [sp.update(s) for s in _stamps((0, 5), (2000, 3))]
    assert flags == [True, False, False, False, False, True, False, False]
    assert sp.trial == 1


def test_gap_exactly_at_threshold_is_not_a_new_trial() -> None:
    sp = TrialSplitter(100)
    assert [sp.update(S(t)) for t in (0, 100, 201, 150, 200, 301)] == [
        True,
        False,
        True,
        False,
        False,
        False,
    ]


def test_single_backward_and_bad_stamps_never_start_a_trial_nor_move_the_reference() -> None:
    sp = TrialSplitter(1000)
    assert sp.update(S(10_000))
    assert not sp.update(S(0))  # out of order by far more than the gap
    assert not sp.update(S(10_500))  # measured from 10_000, not from 0
    assert not sp.update(S(True))  # type: ignore[arg-type]
    assert not sp.update(object())
    assert sp.update(S(12_000))


def test_restarted_source_starts_a_trial_after_resync_contiguous_samples() -> None:
    sp = TrialSplitter(500_000_000, resync=3)
    first = _stamps((60_000, 10))  # a trial at 60 s of source time
    restarted = _stamps((0, 5))  # the controller restarted: its clock begins at 0 again
    flags = [sp.update(s) for s in first + restarted]
    assert flags == [True] + [False] * 9 + [False, False, True, False, False]
    assert sp.trial == 1


def test_backward_samples_that_do_not_continue_one_another_never_resync() -> None:
    sp = TrialSplitter(1000, resync=3)
    assert sp.update(S(100_000))
    # far behind, but scattered (each jump > gap) or repeated: out of order, not a restart
    assert not any(sp.update(S(t)) for t in (0, 5_000, 10_000, 10_000, 10_000))
    assert sp.trial == 0


def test_split_trials_groups_in_order() -> None:
    samples = _stamps((0, 4), (5000, 2), (9000, 1))
    groups = list(split_trials(samples, 500_000_000))
    assert [len(g) for g in groups] == [4, 2, 1]
    assert [s for g in groups for s in g] == samples
    assert list(split_trials([], 1)) == []


def test_gap_is_checked() -> None:
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ConfigError):
            TrialSplitter(bad)  # type: ignore[arg-type]
    with pytest.raises(ConfigError):
        TrialSplitter(1000, resync=0)

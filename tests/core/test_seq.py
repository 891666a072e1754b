"""core/stream/seq.py: seq counters a forged value cannot inflate."""

from __future__ import annotations

import pytest

from propid.core.errors import ConfigError
from propid.core.stream.seq import SeqTracker


def _run(seqs: list[int], **kw: int) -> SeqTracker:
    t = SeqTracker(**kw)
    for s in seqs:
        t.update(s)
    return t


def test_in_order_counts_nothing() -> None:
    t = _run(list(range(100)))
    assert (t.missing, t.gaps, t.resets, t.backwards, t.outliers) == (0, 0, 0, 0, 0)
    assert t.last == 99


def test_real_gap_counts_missing_once_confirmed() -> None:
    t = SeqTracker()
    assert [t.update(s) for s in [0, 1, 2, 10, 11, 12]] == [0, 0, 0, 0, 7, 0]
    assert (t.missing, t.gaps) == (7, 1)


def test_forged_far_jump_is_one_outlier_not_a_gap() -> None:
    t = _run([0, 1, 2, 10**18, 3, 4, 5])
    assert (t.missing, t.gaps, t.resets, t.outliers) == (0, 0, 0, 1)
    assert t.last == 5


def test_forged_near_jump_is_an_outlier_too() -> None:
    t = _run([0, 1, 2, 500, 3, 4])
    assert (t.missing, t.outliers) == (0, 1)


def test_twenty_forged_values_cost_twenty_outliers() -> None:
    seqs = [0, 1, 2]
    for k in range(20):
        seqs += [10**15 + 7919 * k, 3 + k]
    t = _run(seqs)
    assert (t.missing, t.gaps, t.resets, t.outliers) == (0, 0, 0, 20)


def test_restarted_publisher_is_a_reset() -> None:
    t = _run([100, 101, 102, 0, 1, 2])
    assert (t.missing, t.resets, t.backwards) == (0, 1, 0)
    assert t.last == 2


def test_implausible_jump_confirmed_is_a_reset_without_missing() -> None:
    t = _run([0, 1, 5 * 10**17, 5 * 10**17 + 1, 5 * 10**17 + 2], max_jump=1000)
    assert (t.missing, t.resets) == (0, 1)


def test_duplicates_and_late_messages_do_not_move_the_reference() -> None:
    t = _run([0, 1, 2, 2, 1, 3, 4])
    assert (t.backwards, t.missing, t.outliers, t.last) == (2, 0, 0, 4)


def test_config_checked() -> None:
    with pytest.raises(ConfigError, match="seq.max_jump"):
        SeqTracker(max_jump=0)

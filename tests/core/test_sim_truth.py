"""Truth labels from contacts, and the in-order check used by the batch test."""

from __future__ import annotations

from propid.core.sim.contact import BIT_A, BIT_B, BIT_BOTTOM, BIT_SIDE, BIT_TABLE
from propid.core.sim.truth import SubtaskTracker, classify, subtasks_in_order


def test_classify_follows_the_task_table() -> None:
    assert classify(0, False) == 0
    assert classify(BIT_TABLE, False) == 2
    assert classify(BIT_A, False) == 3
    assert classify(BIT_A | BIT_B, False) == 4
    assert classify(BIT_B | BIT_BOTTOM, False) == 5
    assert classify(BIT_A | BIT_B | BIT_BOTTOM, False) == 5
    assert classify(BIT_SIDE | BIT_BOTTOM, False) == 6
    assert classify(BIT_BOTTOM, False) == 0
    assert classify(0, True) == 7


def test_tracker_holds_through_bounces_and_allows_the_retry() -> None:
    t = SubtaskTracker()
    seq = [0, BIT_TABLE, 0, BIT_TABLE, BIT_A, 0, BIT_TABLE, BIT_A, BIT_A | BIT_B, BIT_A]
    got = [t.update(m, False) for m in seq]
    assert got == [1, 2, 2, 2, 3, 3, 2, 3, 4, 4]
    assert t.update(0, True) == 7


def test_subtasks_in_order() -> None:
    assert subtasks_in_order([1, 1, 2, 3, 4, 5, 6, 7])
    assert subtasks_in_order([1, 2, 3, 2, 3, 4, 5, 6, 7, 7])
    assert not subtasks_in_order([1, 2, 3, 5, 6, 7])  # skipped 4
    assert not subtasks_in_order([1, 2, 3, 4, 5, 6])  # never released
    assert not subtasks_in_order([1, 2, 4, 3, 4, 5, 6, 7])
    assert not subtasks_in_order([1, 2, 3, 4, 3, 4, 5, 6, 7])  # only 3 → 2 may go back
    assert not subtasks_in_order([])

"""Ground-truth subtask labels from the true contact state (docs/model.md task decomposition).

The label is the subtask being performed. It advances when the contact state of a later
subtask appears and otherwise holds (so a momentary bounce or an unnamed contact does not
change it); the one way back is the retry of the paper's trial: after tipping into the hole
(3) the peg is back on the table alone (2).

    released                       → 7 release
    peg_side_on_right_wall         → 6 insertion complete
    peg_corner_on_right_wall + bottom → 5 seat
    hole_corner_on_peg_side + peg_corner_on_right_wall → 4
    hole_corner_on_peg_side        → 3
    corner_on_table (alone)        → 2
"""

from __future__ import annotations

from collections.abc import Iterable

from propid.core.sim.contact import BIT_A, BIT_B, BIT_BOTTOM, BIT_SIDE, BIT_TABLE


def classify(mask: int, released: bool) -> int:
    """Subtask whose contact state ``mask`` is, or 0 when it names none."""
    if released:
        return 7
    if mask & BIT_SIDE:
        return 6
    if mask & BIT_B and mask & BIT_BOTTOM:
        return 5
    if mask & BIT_A:
        return 4 if mask & BIT_B else 3
    if mask == BIT_TABLE:
        return 2
    return 0


class SubtaskTracker:
    """Stepped labeller: ``update(mask, released) -> subtask`` (1..7)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.label = 1

    def update(self, mask: int, released: bool) -> int:
        c = classify(mask, released) if mask or released else 0
        if c > self.label or (c == 2 and self.label == 3):
            self.label = c
        return self.label


def subtasks_in_order(labels: Iterable[int]) -> bool:
    """True when a label sequence starts at 1, ends at 7 and visits 1..7 in order without
    skipping one; the only step back allowed is the retry 3 → 2."""
    runs: list[int] = []
    for x in labels:
        x = int(x)
        if not runs or runs[-1] != x:
            runs.append(x)
    if not runs or runs[0] != 1 or runs[-1] != 7:
        return False
    top = 1
    for prev, cur in zip(runs[:-1], runs[1:], strict=True):
        if cur < prev:
            if not (prev == 3 and cur == 2):
                return False
        elif cur > top + 1:
            return False
        top = max(top, cur)
    return top == 7

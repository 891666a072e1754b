"""The joint refinement's values substituted into later subtasks' tests (issue 9 item 3).

The chained estimates (paper §III-A step 6) carry each subtask's own errors into the next:
the slide alone separates the peg length L from the table offset B only through the peg's
rocking (``−b cos θ`` is nearly the intercept), so L and B come out with correlated errors
of up to millimetres on weak rocking, friction or an uncalibrated arm. They cancel in the
subtasks estimated at the slide's angles but not at the seat's and complete's, where the peg
is nearly upright: the complete test (the wall's top corner on the peg's side, every
parameter known) then fails by L's error times sin θ of the insertion. The joint refinement
(core/ident/refine.py) over the accepted samples so far fits every earlier contact at once
(the insertion's angles pin L) with the arm's compliance; ``Anchor`` runs it when a subtask
is entered after ``anchor_after`` estimating subtasks, and its values replace the chained
ones where a test substitutes them (core/ident/store.py ``EstimateStore.anchor``).

The published chained estimates (``Segmenter.estimates()``) are not changed: they stay the
paper's. The recorder is the one the live service and ``identify`` refine from
(``Segmenter.refiner``), so nothing is recorded twice.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from propid.core.ident.records import Interval
from propid.core.ident.refine import RefineConfig
from propid.core.ident.refiner import Refiner
from propid.core.model.task import TaskDecomposition


class Anchor:
    """When to refine for substitution and which values to take.

    Parameters
    ----------
    task
        The subtask decomposition.
    refiner
        The segmenter's recorder (fed every admitted sample).
    after
        Anchor on entering a contact subtask that follows at least this many subtasks
        with estimates in the cycle (0: never).
    """

    def __init__(self, task: TaskDecomposition, refiner: Refiner, after: int) -> None:
        self.task = task
        self.refiner = refiner
        self.after = after
        self.runs = 0  # refinements run
        self.failures = 0  # refinements that gave nothing (too few samples, numerics)
        self.values: dict[str, float] = {}

    def reset(self) -> None:
        """A new cycle (its geometry may differ): forget the values."""
        self.values = {}

    def due(self, index: int) -> bool:
        """Entering the 0-based subtask ``index``: whether to refine first."""
        subs = self.task.subtasks
        if self.after <= 0 or index >= len(subs) or not subs[index].has_contact:
            return False
        return sum(1 for s in subs[:index] if s.estimates) >= self.after

    def refine(self, index: int, intervals: Sequence[Interval]) -> dict[str, float]:
        """Refine over the samples so far and keep the values of the properties estimated
        before subtask ``index`` (0-based; the subtask entered, or the current one while the
        next is built: its own estimate is then re-solved at the anchored values); the
        values kept (SI), {} on failure."""
        self.runs += 1
        res = self.refiner.result(intervals, spread=False)  # the values only
        if not res.ok:
            self.failures += 1
            return {}
        keys = [k for s in self.task.subtasks[:index] for k in s.estimates]
        out: dict[str, float] = {}
        for k in keys:
            e = res.estimates.get(k)
            if e is None:
                continue
            v, sd = float(e.get("value", math.nan)), float(e.get("std", math.nan))
            if math.isfinite(v) and math.isfinite(sd):
                out[k] = v
        self.values.update(out)
        return out


def default_refine(window: int, guard: int | None) -> RefineConfig:
    """The refinement the segmenter anchors with when none is given: the defaults (the
    compliance unknown, with its prior) at the segmenter's window and guard."""
    return RefineConfig(window=window, boundary_guard=guard)

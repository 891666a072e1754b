"""When the segmenter runs the joint refinement (core/refiner.py) and what it last gave.

The refinement goes stale on each event or estimates change of the core Segmenter; it is run
at most once per ``period_s`` while samples stream, and at once when the stream pauses or a
trial ends (the service decides which; :meth:`RefineSchedule.due` says whether it may)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from propid.core.ident.refine import RefineResult
from propid.core.ident.refiner import Refiner
from propid.core.ident.segmenter import Interval

from .rig import LearnedCompliance
from .runtime import BadInput


class RefineSchedule:
    """The refiner (None when the refinement is off) and its bookkeeping: ``result`` the last
    RefineResult (None before one, after a failure or a new trial), ``at`` the service's
    sample count when it was computed (-1 before), ``count`` the runs, ``stale`` whether the
    trial moved on since, ``publishing`` while its estimates message is being sent."""

    def __init__(self, refiner: Refiner | None, period_s: float) -> None:
        self.refiner = refiner
        self.period_s = period_s
        self.count = 0
        self.result: RefineResult | None = None
        self.at = -1
        self.stale = False
        self.publishing = False
        self._due = 0.0  # monotonic time before which no periodic refinement runs
        self.learned = LearnedCompliance()  # the arm's, carried from trial to trial
        #: The learned compliance the current trial started from ([common]'s keys; {} none).
        self.prior: dict[str, float] = {}

    def mark_stale(self) -> None:
        """The trial moved on (an event, changed estimates, a resume): refine again."""
        self.stale = self.refiner is not None

    @property
    def pending(self) -> bool:
        """A refinement is due or its message is not out yet (health's ``refine_pending``)."""
        return self.stale or self.publishing

    def due(self, idle: bool) -> bool:
        """Stale, and the stream paused (``idle``) or the period since the last run passed."""
        return self.stale and (idle or time.monotonic() >= self._due)

    def run(
        self,
        intervals: Callable[[], Sequence[Interval]],
        samples: int,
        bad: BadInput,
        start: Callable[[], dict[str, float]] | None = None,
    ) -> bool:
        """Refine over the trial's ``intervals()`` (fitted from ``start()`` too: the
        segmenter's ``refine_start``) if stale; a failure is reported through
        ``bad`` and leaves ``result`` None. Sets ``publishing``: the caller publishes the
        estimates, then clears it. False when there was nothing to do."""
        if self.refiner is None or not self.stale:
            return False
        try:
            self.result = self.refiner.result(intervals(), start() if start else None)
        except Exception as e:  # noqa: BLE001 - a numerical failure must not stop the service
            bad.report("refine", f"joint refinement failed: {e}")
            self.result = None
        self.count += 1
        self.at = samples
        self._due = time.monotonic() + self.period_s
        self.publishing = True  # health reports pending until the message is out
        self.stale = False
        return True

    def learn(self, calibrated: bool) -> LearnedCompliance | None:
        """After a trial: learn the arm's compliance from its last result, unless the rig is
        ``calibrated``; the learned state when it changed (the next trial's prior)."""
        res = self.result
        if calibrated or res is None or not res.ok or not self.learned.learn(res.estimates):
            return None
        self.prior = self.learned.common()
        return self.learned

    def reset_refiner(self) -> None:
        """A new trial: the refiner forgets the previous one."""
        if self.refiner is not None:
            self.refiner.reset()

    def clear(self) -> None:
        """A new trial: no result, nothing stale."""
        self.result, self.at = None, -1
        self.stale = False

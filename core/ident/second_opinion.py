"""A second opinion on a transition the plausibility gate refused (``second_opinion``).

The gate (core/ident/plausibility.py) refuses a next hypothesis whose window estimates
contradict what is known. On an uncalibrated arm what is known can itself be off: a slow
push drifts along the slide like a slope and puts the chained table line 10–17 mm off, so
every insertion window is refused until the trial ends. And a peg that turns by only a
degree in the insertion leaves the window's free fit of the hole corner wandering 20–100 mm
along its side, off a right table line. docs/segmenter.md has the figures. Two opinions:

- the refit with the window: the anchoring's refit (core/ident/anchor.py
  ``Anchor.reconsider``) of the cycle's rows together with the candidate window's, the
  compliance unknown; the hypothesis rebuilt at its values and taken when it passes and is
  plausible there (the values are then kept, as a refit's); at most every half window;
- the corner on the line: for a hole corner off a refit's table line, the window fits a
  corner on that line as well (``plausibility.corner_on_table_line``, in the frame of the
  compliance learned so far): the hypothesis as it is, unless a refit with the window
  passes (tried then, whatever the rate limit). Not against a chained table line: a corner
  on a line 10 mm off fits a peg turning by a degree as well.

A slide window taken for the insertion puts the corner 20–40 mm off the refit's line too:
it stays refused.

Two more cases are not refusals:

- a peg that turns by well under a degree over the window fails the insertion's R²
  outright (:meth:`SecondOpinion.unexcited`); the corner on the refit's table line is then
  the test, and its α the anchored corner;
- a slide rocked by only a degree or two determines three of its four parameters, so there
  is no peg to build the insertion's test with (:meth:`SecondOpinion.undetermined`): the
  insertion's window is fitted on the slide's valley of equally good fits with the corner
  on the table line (core/ident/valley.py), which the peg's turn determines; its values
  are substituted.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from propid.core.ident.acceptance import accept_fit, thresholds
from propid.core.ident.anchor import Anchor, physical
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.estimator import LSAccumulator
from propid.core.ident.history import SampleHistory
from propid.core.ident.hypothesis import Hypothesis, HypothesisBuilder
from propid.core.ident.plausibility import OFF_TABLE, corner_on_table_line, refused
from propid.core.ident.records import Interval
from propid.core.ident.refiner import Refiner
from propid.core.ident.store import EstimateStore
from propid.core.ident.valley import Valley, fit_insertion, fit_valley, valley
from propid.core.model.properties import Contact
from propid.core.model.regressors import clearance
from propid.core.model.task import SubtaskSpec

#: How each opinion is counted (``SecondOpinion.counts``, the state's ``second_opinions``).
REFIT = "refit with the window"
ON_LINE = "corner on the table line"
UNEXCITED = "corner on the table line, the peg turning too little to fit it"
VALLEY = "the peg from the insertion, the slide's rocking too weak to determine it"
#: A window turning by less than this (rad) leaves the free fit of the hole corner
#: unexcited: its corner wanders tens of millimetres along the peg's side (rig seed 109 of
#: bench/accuracy.py turns by 0.35° over a window; seed 84, whose free fit passes later,
#: by 2.4°).
UNEXCITED_TURN = math.radians(1.0)
#: How far (rad) a slide window's angles may leave those its accepted windows rocked
#: over and still be tested on its valley (``SecondOpinion.fits_valley``): the valley
#: holds where the rows are, and the weak rocking that leaves one is 1–2°.
VALLEY_MARGIN = math.radians(1.0)
#: The valley cache's row count of an accumulator that is excited (it stays so).
_EXCITED = -1


class SecondOpinion:
    """Second opinions on refused transitions (module docstring).

    Parameters
    ----------
    config
        The segmenter's (``second_opinion``, ``window``, ``residual_tol``,
        ``learn_compliance``).
    anchor, refiner
        The segmenter's anchoring and recorder; without a refit (None, or an anchor that
        does not refit) there is no second opinion.
    history, builder, store
        The segmenter's held samples, hypothesis builder and estimators.
    """

    def __init__(
        self,
        config: SegmenterConfig,
        anchor: Anchor | None,
        refiner: Refiner | None,
        history: SampleHistory,
        builder: HypothesisBuilder,
        store: EstimateStore,
    ) -> None:
        self.config = config
        self._anchor = anchor if anchor is not None and anchor.refine is not None else None
        self._refiner = refiner
        self._history = history
        self._build = builder
        self._store = store
        #: Refused transitions taken, by how (:data:`REFIT`, :data:`ON_LINE`).
        self.counts: dict[str, int] = {}
        self._next_k = 0  # the first sample a refit may be tried again
        #: (slide accumulator, its row count or _EXCITED, its valley): a cache.
        self._valley: tuple[LSAccumulator, int, Valley | None] | None = None

    def consider(
        self,
        hyp: Hypothesis,
        why: str,
        correction: tuple[float, float],
        intervals: Sequence[Interval],
        since_ns: int | None,
        on_run: int,
    ) -> Hypothesis | None:
        """The hypothesis to take for ``hyp``, refused for ``why``, or None (the refusal
        stands). ``correction``: the compliances the live poses are corrected by now;
        ``intervals`` from ``since_ns`` on: this cycle's; ``on_run``: the contact gate's
        run (samples)."""
        a = self._anchor
        if a is None or self._refiner is None or not self.config.second_opinion:
            return None
        k = self._history.latest
        on_line = False
        if why == OFF_TABLE and "table_offset" in {**a.values, **a.ahead}:
            points = self._window_points(correction)
            on_line = corner_on_table_line(points, hyp.known, self.config.residual_tol) is not None
        if k < self._next_k and not on_line:
            return None
        new = self._refit(hyp, intervals, since_ns, on_run)
        if new is not None:
            self._count(REFIT)
            return new
        if on_line:
            self._count(ON_LINE)
            return hyp
        return None

    def unexcited(self, hyp: Hypothesis, correction: tuple[float, float]) -> Hypothesis | None:
        """A 1-contact insertion ``hyp`` (``correction``: as in :meth:`consider`) whose window
        test failed because the peg barely turns: τ = X cos θ + Y sin θ − w/2 is then
        constant along the motion (the peg slides along its side over the corner), R² has
        nothing to explain and the free fit of (α, β) wanders along the side. Taken when the
        window turns by less than :data:`UNEXCITED_TURN`, fits a corner on the refit's table
        line (``corner_on_table_line``), moves by at least ``min_spread``, and ends with the
        peg's lowest corner ``liftoff_clearance`` below the table (in the hole: in a slide
        it is on the line, and a pause or a rocking in place there fits the line too): the
        hypothesis, its corner (α, Mα + B) anchored; None otherwise."""
        a, cfg = self._anchor, self.config
        if a is None or not cfg.second_opinion:
            return None
        if Contact.HOLE_CORNER_ON_PEG_SIDE not in hyp.spec.fitted:
            return None
        anchored = {**a.values, **a.ahead}
        if "table_offset" not in anchored:
            return None  # not against a chained table line (module docstring)
        if self._history.spread2() < cfg.min_spread**2:
            return None
        values = {**hyp.known, **anchored}
        points = self._window_points(correction)
        turn = max(p[2] for p in points) - min(p[2] for p in points)
        if turn >= UNEXCITED_TURN:
            return None  # the free fit is excited: its test's verdict stands
        x, y, th = points[-1]
        h = clearance(x, y, math.cos(th), math.sin(th), values)
        if h is None or h > -cfg.liftoff_clearance:
            return None
        alpha = corner_on_table_line(points, values, cfg.residual_tol)
        if alpha is None:
            return None
        a.values["hole_corner_x"] = alpha
        a.values["hole_corner_y"] = values["table_slope"] * alpha + values["table_offset"]
        self._store.anchor(a.values)
        self._count(UNEXCITED)
        return hyp

    def undetermined(
        self,
        spec: SubtaskSpec,
        nxt: SubtaskSpec,
        known: dict[str, float],
        correction: tuple[float, float],
        on_run: int,
    ) -> Hypothesis | None:
        """The 1-contact insertion ``nxt`` after a slide ``spec`` that has settled with no
        estimate, its rocking too weak to determine the peg (core/ident/valley.py):
        taken when the window fits it on the slide's valley with the corner on the table
        line (R² as a window fit's, the excitation bound, RMS ≤ ``residual_tol``), moves
        by ``min_spread``, ends with the peg's lowest corner ``liftoff_clearance`` below
        the table, and its values describe a peg and a hole. The values are anchored and
        the hypothesis built at them; None otherwise. ``known``, ``correction``,
        ``on_run``: the substituted values so far, as :meth:`consider`."""
        a, cfg = self._anchor, self.config
        if a is None or not cfg.second_opinion:
            return None
        if Contact.HOLE_CORNER_ON_PEG_SIDE not in nxt.fitted:
            return None
        vl = self.valley_of(spec)
        if vl is None or self._history.spread2() < cfg.min_spread**2:
            return None
        points = self._window_points(correction)
        fit = fit_insertion(vl, points)
        if fit is None or not fit.cond <= cfg.max_cond:
            return None
        if not accept_fit(fit.r2, fit.ss_res, thresholds(cfg, 2, False)):
            return None
        if fit.ss_res > len(points) * cfg.residual_tol**2:
            return None
        values = {**known, **fit.values}
        if not physical(values, cfg.plausible_table_tol):
            return None
        x, y, th = points[-1]
        h = clearance(x, y, math.cos(th), math.sin(th), values)
        if h is None or h > -cfg.liftoff_clearance:
            return None  # the peg's corner still on the table: a slide
        a.values.update(fit.values)
        self._store.anchor(a.values, a.ahead)
        self._store.complete((spec.index, Contact.CORNER_ON_TABLE), vl, fit.s, fit.s_std)
        a.valley_slides.add(spec.index)
        self._count(VALLEY)
        return self._build.following(nxt, values, None, 0, on_run)

    def valley_of(self, spec: SubtaskSpec) -> Valley | None:
        """The valley of a slide ``spec`` (its latest attempt) whose rows determine all but
        one direction of its parameters (core/ident/valley.py); None otherwise, or while
        nothing is committed."""
        if self._anchor is None or not self.config.second_opinion:
            return None
        if tuple(spec.fitted) != (Contact.CORNER_ON_TABLE,):
            return None
        accs = self._store.accumulators.get((spec.index, Contact.CORNER_ON_TABLE))
        if not accs:
            return None
        acc = accs[-1]
        cached = self._valley
        if cached is not None and cached[0] is acc and cached[1] in (acc.n, _EXCITED):
            return cached[2]
        # on a copy: reading folds the queued rows, which would move the block boundaries
        # of the live factorisation (the same least squares, other rounding)
        held, max_cond = acc.copy(), self.config.attempt_max_cond
        if held.excited(max_cond):
            self._valley = (acc, _EXCITED, None)  # rows only add: excited for good
            return None
        self._valley = (acc, acc.n, valley(held, max_cond))
        return self._valley[2]

    def fits_valley(self, spec: SubtaskSpec, rocked: tuple[float, float]) -> bool:
        """The current slide ``spec``'s window, which passed its own test after the slide
        had settled once (stopped passing with the force on), is also its valley's (if it
        has one: :meth:`valley_of`): it fits it at some s within ``residual_tol`` RMS, and
        its angles stay within :data:`VALLEY_MARGIN` of those the slide's accepted windows
        ``rocked`` over (rad, lowest and highest). Unexcited, the 4-parameter fit passes
        the insertion's windows as well, and s fitted per window absorbs an offset away
        from the slide's angles: an insertion window 15° from them fitted at 0.35 mm RMS
        (the rows' scatter 0.015 mm; dynamic simulator, seed 2 of the weak-rocking
        operator), one turning 3° beyond them at 0.2–0.33 mm (kinematic rig), so the slide
        took them. Not before it settled: a valley of 30 samples on an uncalibrated arm
        missed the slide's own later windows by 0.5–2 mm (kinematic rig seeds 4, 22, 39,
        44, 46, 48 of bench/accuracy.py); nor on fewer than ``min_accepted`` rows (5 rows
        missed by 1–4.5 mm, seeds 2057–2066)."""
        vl = self.valley_of(spec)
        if vl is None or vl.n < self.config.min_accepted:
            return True
        points = self._history.window_points()
        lo, hi = rocked
        if any(not lo - VALLEY_MARGIN <= p[2] <= hi + VALLEY_MARGIN for p in points):
            return False
        return fit_valley(vl, points) <= self.config.residual_tol

    def reset(self) -> None:
        """A new cycle or retry: no valley carried over."""
        self._valley = None
        if self._anchor is not None:
            self._anchor.valley_slides.clear()

    def _window_points(self, correction: tuple[float, float]) -> list[tuple[float, float, float]]:
        """The window's (x, y, θ) in the frame of the compliance learned so far (the live
        poses are corrected by ``correction``)."""
        a = self._anchor
        assert a is not None
        dc = dct = 0.0
        if a.learned is not None and self.config.learn_compliance:
            dc, dct = a.learned[0] - correction[0], a.learned[1] - correction[1]
        return self._history.window_points(dc, dct)

    def _refit(
        self,
        hyp: Hypothesis,
        intervals: Sequence[Interval],
        since_ns: int | None,
        on_run: int,
    ) -> Hypothesis | None:
        """The hypothesis rebuilt at the refit with the candidate window's rows, or None."""
        a, rec = self._anchor, self._refiner
        assert a is not None and rec is not None
        w = self.config.window
        self._next_k = self._history.latest + max(w // 2, 1)
        spec = hyp.spec
        runs = [iv for iv in intervals if since_ns is None or iv.start_ns >= since_ns]
        data = dict(rec.rows(runs, since_ns))
        # the window's samples recorded so far (the current one is recorded after its step)
        for c, d in rec.recent_rows(w - 1, spec.index).items():
            data[c] = np.concatenate((data[c], d)) if c in data else d
        fit = a.reconsider(data, {**hyp.known, **hyp.window_estimates()}, spec.index - 1)
        if fit is None:
            return None
        known = {key: fit.get(key, v) for key, v in hyp.known.items()}
        new = self._build.following(spec, known, None, hyp.ready_n, on_run)
        if not new.accepted or refused(new, known, self.config, {}) is not None:
            return None
        a.adopt(fit, spec.index - 1)
        self._store.anchor(a.values)
        return new

    def _count(self, how: str) -> None:
        self.counts[how] = self.counts.get(how, 0) + 1

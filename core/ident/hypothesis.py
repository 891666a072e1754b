"""A subtask hypothesis: the window tests of its contacts, fed the same samples.

Each contact is tested over the moving window (paper §III-A steps 2–4) in one of three ways
(core/ident/acceptance.py has the limits):

- ``fit``: the contact's regression τ = Φθ (core/model/regressors.py) fitted over the window
  (core/ident/window_ls.py), accepted by R² ≥ α_R or the χ² test, and an excitation bound;
- ``single``: one unknown (ρ_j, D): the window's σ ≤ β_σ (or χ²) and the window moved;
- ``residual`` / ``consistency``: every parameter known: Σ r² over the window ≤ n·tol².
  A consistency test checks a fitted contact against its own subtask's estimate so far.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from propid.core.ident.acceptance import (
    ExcitationWindow,
    Thresholds,
    accept_fit,
    accept_residual,
    accept_single,
    thresholds,
)
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.history import SampleHistory
from propid.core.ident.inputs import Pose
from propid.core.ident.records import TestRecord
from propid.core.ident.window_ls import WindowedLS, WindowFit
from propid.core.model.properties import Contact
from propid.core.model.regressors import MODELS, ContactModel
from propid.core.model.task import SubtaskSpec

#: Fewest samples between refactorisations of a window fit.
_MIN_REFACTOR = 15

#: The window's spread² (m²), read only when a test needs it (core/ident/history.py).
Spread = Callable[[], float]


class ContactTest:
    """The window test of one contact.

    Parameters
    ----------
    contact
        The contact tested.
    fitted
        Fit its regression (its parameters unknown) rather than test its residual.
    known
        Property values substituted (SI); a residual test needs all of the contact's.
    config
        Window length and thresholds.
    spread
        The window's spread², for tests that require the window to move.
    """

    def __init__(
        self,
        contact: Contact,
        fitted: bool,
        known: dict[str, float],
        config: SegmenterConfig,
        spread: Spread,
    ) -> None:
        m: ContactModel = MODELS[contact]
        self.model = m
        self.contact = contact.value
        self.window = config.window
        self.spread = spread
        self.fit: WindowFit | None = None
        self.cond = math.nan
        self.ok = False
        #: A pause is constant in any single unknown: the window must also move.
        self.moving = False
        self.ss = math.nan
        self.exc: ExcitationWindow | None = None
        self.wls: WindowedLS | None = None
        self.res: Callable[..., float] | None = None
        if fitted:
            self.kind = m.kind
            self.q = tuple(known[k] for k in m.needs)
            self.row = m.row_at(self.q)  # type: ignore[misc]  # (φ..., τ), q bound
            # refactorised every half window, but not more often than every 15 samples
            # (the fast path's short windows would otherwise refactorise every few samples)
            every = max(config.window // 2, _MIN_REFACTOR)
            self.wls = WindowedLS(m.n_params, config.window, refactor_every=every)
            if m.n_params >= 2:
                self.exc = ExcitationWindow(m.n_params, config.window)
            self.thr: Thresholds = thresholds(config, m.n_params, m.has_intercept)
        else:
            self.kind = "residual"
            self.q = tuple(known[k] for k in m.residual_needs)
            self.res = m.residual_at(self.q)  # type: ignore[misc]  # r², q bound
            self.ring = [0.0] * config.window  # r² of the window's samples
            self.last_r2 = 0.0  # the newest sample's r²
            self.ss = 0.0
            self.head = 0
            self.n = 0
            self.thr = thresholds(config, 0, False)

    def update(self, x: float, y: float, c: float, s: float, th: float) -> bool:
        """Feed one sample; True when this contact's window passes (False while filling)."""
        if self.res is not None:
            self.ok = ok = self._residual_step(self.res(x, y, c, s, th))
            return ok
        row = self.row(x, y, c, s, th)
        exc = self.exc
        if exc is not None:
            exc.push(row, self.window)  # reads the row's first p entries (φ)
        assert self.wls is not None
        fit = self.fit = self.wls.update_row(row)
        if fit is None:
            self.cond = math.nan
            self.ok = False
            return False
        if exc is None:
            self.cond = 1.0
            ok = accept_single(fit.sigma, fit.ss_res, self.spread, self.thr)
        else:
            self.cond = math.nan
            ok = accept_fit(fit.r2, fit.ss_res, self.thr)
            if ok:  # the excitation bound only when the fit passes (it costs a 4×4 det)
                self.cond = exc.bound()
                ok = self.cond <= self.thr.max_cond
        self.ok = ok
        return ok

    def _residual_step(self, r2: float) -> bool:
        """Slide the window's Σ r² by one sample (re-summed once per window: no drift)."""
        self.last_r2 = r2
        w, h = self.window, self.head
        if self.n < w:
            self.n += 1
            ss = self.ss + r2
        else:
            ss = self.ss + (r2 - self.ring[h])
        self.ring[h] = r2
        h += 1
        if h == w:
            h = 0
            ss = math.fsum(self.ring)
        self.head = h
        self.ss = ss
        ok = self.n == w and accept_residual(ss, self.thr)
        if ok and self.moving:
            ok = self.spread() >= self.thr.min_spread2
        return ok

    def replay(self, pts: Sequence[Pose]) -> bool:
        """Feed buffered samples, oldest first: the same state and answer as ``update`` on
        each in turn; samples that cannot complete the window are only stored (``update``
        would return False for them)."""
        head, last = pts[:-1], pts[-1]
        if head and self.res is None:
            rows = [self.row(x, y, c, s, th) for x, y, c, s, th, _ in head]
            if self.exc is not None:
                for row in rows:
                    self.exc.push(row, self.window)
            assert self.wls is not None
            self.wls.prefill(rows)
        elif head and self.n + len(head) < self.window:  # filling: no wrap, no test
            for x, y, c, s, th, _ in head:
                r2 = self.last_r2 = self.res(x, y, c, s, th)  # type: ignore[misc]
                self.ss = self.ss + r2
                self.ring[self.head] = r2
                self.head += 1
            self.n += len(head)
        else:
            for x, y, c, s, th, _ in head:
                self.update(x, y, c, s, th)
        return self.update(last[0], last[1], last[2], last[3], last[4])

    def record(self, role: str, subtask: int) -> TestRecord:
        """This test's state, for the segmenter's per-sample report."""
        return TestRecord(
            role, subtask, self.contact, self.kind, self.fit, self.ss, self.cond, self.ok,
            self.model, self.q,
        )  # fmt: skip


class Hypothesis:
    """All contact tests of one subtask.

    With ``consistency`` (the subtask's own estimates so far), each fitted contact whose
    estimate is known is also tested by its residual against that estimate; its window fit
    is then advisory — fed only when ``details`` is on (for the report), never deciding.

    Parameters
    ----------
    spec
        The subtask.
    known
        Property values substituted into its tests (SI).
    config, spread
        As :class:`ContactTest`.
    consistency
        The subtask's own estimates so far, or None.
    details
        Keep the advisory fits fed.
    reuse
        Tests to keep, with their windows (the same substituted values).
    """

    def __init__(
        self,
        spec: SubtaskSpec,
        known: dict[str, float],
        config: SegmenterConfig,
        spread: Spread,
        consistency: dict[str, float] | None = None,
        details: bool = True,
        reuse: list[ContactTest] | None = None,
    ) -> None:
        self.spec = spec
        self.known = dict(known)
        if reuse is not None:
            self.tests = list(reuse)
        else:
            self.tests = [
                ContactTest(c, c in spec.fitted, known, config, spread) for c in spec.contacts
            ]
        #: Fitted contacts tested against their own estimate (their fits are advisory).
        self._gated: set[str] = set()
        if consistency is not None:
            for c in spec.fitted:
                if all(k in consistency for k in MODELS[c].residual_needs):
                    t = ContactTest(c, False, consistency, config, spread)
                    t.kind = "consistency"
                    t.moving = MODELS[c].kind == "single"
                    self.tests.append(t)
                    self._gated.add(c.value)
        self._details = details
        self.index()
        self.accepted = False
        #: Committed samples when this hypothesis was built (it is rebuilt as they double).
        self.ready_n = 0

    def index(self) -> None:
        """Sort the tests into those that decide acceptance and the advisory fits."""
        self.gates = [t for t in self.tests if t.res is not None or t.contact not in self._gated]
        self.advisory = [t for t in self.tests if t not in self.gates] if self._details else []

    def update(self, x: float, y: float, c: float, s: float, th: float) -> bool:
        """Feed one sample to every test; True when every deciding test passes."""
        ok = True
        for t in self.gates:
            if not t.update(x, y, c, s, th):
                ok = False
        for t in self.advisory:
            t.update(x, y, c, s, th)
        self.accepted = ok
        return ok

    def replay(self, pts: Sequence[Pose]) -> bool:
        """``update`` on each buffered sample in turn, test by test (the tests are
        independent, and the spread they may read is the current window's throughout)."""
        ok = True
        for t in self.gates:
            if not t.replay(pts):
                ok = False
        for t in self.advisory:
            t.replay(pts)
        self.accepted = ok
        return ok

    def window_estimates(self) -> dict[str, float]:
        """The properties of this window's fits (SI), where they are finite."""
        out: dict[str, float] = {}
        for t in self.tests:
            m, fit = t.model, t.fit
            if fit is not None and m.to_props is not None and all(map(math.isfinite, fit.theta)):
                out.update(zip(m.estimates, m.to_props(fit.theta, t.q), strict=True))
        return out

    def records(self, role: str) -> list[TestRecord]:
        return [t.record(role, self.spec.index) for t in self.tests]


class HypothesisBuilder:
    """Builds hypotheses and feeds them the buffered window, so a new hypothesis decides
    at once as if it had been fed every sample.

    Parameters
    ----------
    config
        Window length and thresholds.
    history
        The held samples (the window replayed, the spread read).
    details
        Feed advisory fits of the current subtask (for the report).
    """

    def __init__(self, config: SegmenterConfig, history: SampleHistory, details: bool) -> None:
        self.config = config
        self.history = history
        self.details = details
        self._needs: dict[int, tuple[str, ...]] = {}

    def can_build(self, spec: SubtaskSpec, known: dict[str, float]) -> bool:
        """Every property the subtask's hypothesis substitutes is known."""
        needs = self._needs.get(spec.index)
        if needs is None:
            union: set[str] = set()
            for cc in spec.contacts:
                m = MODELS[cc]
                union |= set(m.needs if cc in spec.fitted else m.residual_needs)
            needs = self._needs[spec.index] = tuple(sorted(union))
        return all(k in known for k in needs)

    def entered(
        self, spec: SubtaskSpec, known: dict[str, float], retrying: bool, on_run: int
    ) -> Hypothesis:
        """The hypothesis of a subtask just entered. On a retry within one task the earlier
        attempt's estimates constrain the windows from the start (consistency test); a new
        cycle may be a new geometry."""
        hyp = Hypothesis(
            spec,
            known,
            self.config,
            self.history.spread2,
            consistency=known if retrying else None,
            details=self.details,
        )
        pts = self.history.window()
        hyp.accepted = (hyp.replay(pts) if pts else False) and on_run >= self.config.window
        return hyp

    def with_consistency(
        self, current: Hypothesis, known: dict[str, float], committed: int, on_run: int
    ) -> Hypothesis:
        """The current hypothesis with consistency tests against its own estimate so far
        (windows that fit the contact's model only by other parameters — another
        constraint's smooth motion — are then refused). Only the new tests are replayed."""
        keep = [t for t in current.tests if t.kind != "consistency"]
        hyp = Hypothesis(
            current.spec,
            current.known,
            self.config,
            self.history.spread2,
            consistency=known,
            details=self.details,
            reuse=keep,
        )
        hyp.ready_n = committed
        return self._replayed(hyp, [t for t in hyp.tests if t.kind == "consistency"], on_run)

    def following(
        self,
        spec: SubtaskSpec,
        known: dict[str, float],
        old: Hypothesis | None,
        ready_n: int,
        on_run: int,
    ) -> Hypothesis:
        """The next subtask's hypothesis; tests of ``old`` (the previous one for ``spec``,
        fed every sample since, or None) whose substituted values did not change keep their
        windows."""
        hyp = Hypothesis(spec, known, self.config, self.history.spread2)
        hyp.ready_n = ready_n
        fresh = hyp.tests
        if old is not None and old.spec is spec:
            for i, (nt, ot) in enumerate(zip(hyp.tests, old.tests, strict=True)):
                if nt.kind == ot.kind and nt.q == ot.q:
                    hyp.tests[i] = ot
            hyp.index()
            fresh = [t for t in hyp.tests if t not in old.tests]
        return self._replayed(hyp, fresh, on_run)

    def _replayed(self, hyp: Hypothesis, fresh: list[ContactTest], on_run: int) -> Hypothesis:
        pts = self.history.window()
        for t in fresh:
            t.replay(pts)
        hyp.accepted = all(t.ok for t in hyp.gates) and on_run >= self.config.window
        return hyp

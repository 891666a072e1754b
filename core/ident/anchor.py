"""The chain's estimates solved jointly and substituted into later subtasks' tests (issue 9).

The chained estimates (paper §III-A step 6) carry each subtask's own errors into the next:
the slide alone separates the peg length L from the table offset B only through the peg's
rocking (``−b cos θ`` is nearly the intercept), so L and B come out with correlated errors
of up to millimetres on weak rocking, friction or an uncalibrated arm. They cancel in the
subtasks estimated at the slide's angles but not at the seat's and complete's, where the peg
is nearly upright: the complete test (the wall's top corner on the peg's side, every
parameter known) then fails by L's error times sin θ of the insertion.

The later subtasks' rows hold the information that pins L: 2-contact insertion's
ρ_j = X + MY + (w/2)(cos θ + M sin θ) + L(sin θ − M cos θ) (MODEL.md eq. 17) at the
insertion's angles. Each accumulator (core/ident/estimator.py) keeps, besides R and Qᵀ[τ |
∂τ/∂q], the Gram matrix G of [τ | ∂τ/∂q] outside Φ's columns, so its sum of squares at any
substituted properties q is exact: ‖R θ − z(q)‖² + [1; q − q0]ᵀ G [1; q − q0] (τ is linear in
q). ``joint_values`` minimises Σ_s ‖…‖²/σ_s² over every fitted contact's θ at once (σ_s²
each contact's residual variance at the chained solution), q of each subtask the properties
of the θ before it: the exact joint least squares of those contacts' rows so far, from
(p + 1 + m)² numbers per contact — microseconds per evaluation, whatever the trial's length.

``Anchor`` solves it over the first ``after`` subtasks with estimates whenever the next
hypothesis is built for a contact subtask after them, and its values replace the chained
ones where a test substitutes them (``EstimateStore.anchor``). The published chained
estimates (``Segmenter.estimates()``) are not changed: they stay the paper's; the joint
refinement with the arm's compliance (core/ident/refine.py) gives the published final ones.

The joint solve has no arm compliance in it. Where the live tests do not correct the pose
for it (no calibration, nothing learned yet) and the contact force varies within a contact
by ≥ ``MIN_FORCE_VARIATION`` (so c·F is not a constant offset the geometry absorbs), the
anchoring also refits the recorded rows with the compliance unknown (``fit_values``: the
refinement's values, 5–25 ms), from the first subtask with estimates on, and its values
take the joint solve's place: on an uncalibrated 0.2 mm/N arm the joint solve's lengths
are 0.4–0.65 mm off, the refit's 0.08–0.12 mm (tests/core/test_anchor.py). The slide's
chained peg width is 4–8 mm off on some such trials, which put the 1-contact insertion's
hole corner 3–4 mm off the table line, so the plausibility gate refused the insertion for
seconds. The current subtask's refitted values serve only the next subtask's tests
(``ahead``): its own windows, not corrected for the compliance, are still tested against
its chained estimate; they are kept once a later subtask is entered. The refit's
compliances are :attr:`Anchor.learned`: the segmenter corrects its live tests by them from
the next subtask on (docs/segmenter.md, ``learn_compliance``). A solve whose values describe
no peg and hole (:func:`physical`: the refit's or, where that was refused, the joint
solve's — a peg width of −1.5 mm before complete's test on one rig trial, which then never
found complete) anchors nothing: the values before stand.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from propid.core.ident.estimator import LSAccumulator
from propid.core.ident.plausibility import implausible
from propid.core.ident.refine import RefineConfig, fit_values, force_variation
from propid.core.model.properties import Contact
from propid.core.model.regressors import MODELS, ContactModel, derive
from propid.core.model.task import SubtaskSpec, TaskDecomposition

Accumulators = Mapping[tuple[int, Contact], Sequence[LSAccumulator]]
#: The recorded accepted rows per contact, built when asked (``Refiner.rows``).
Rows = Callable[[], Mapping[Contact, np.ndarray]]

#: Relative spread of the contact-force magnitude within a contact or subtask
#: (``refine.force_variation``) from which the anchoring refits with the compliance
#: unknown: the force estimate's noise alone gives ~0.03 (core/sim/kinematic.py), an
#: operator's push varying 20–50 % gives 0.06–0.40.
MIN_FORCE_VARIATION = 0.10


#: Rows per contact the refit takes, the latest (30 s at 50 Hz): it runs inside the
#: segmenter's update and its time grows with the rows (~15 µs a row; 5–25 ms for a 15 s
#: trial), so a minutes-long contact would stall the live state for seconds.
MAX_REFIT_ROWS = 1500


#: A refit's compliance beyond its prior's mean + this many std is not learned
#: (``Anchor._plausible_compliance``; 0.83 mm/N with the default prior).
LEARN_PRIOR_SIGMAS = 4.0


class Anchor:
    """When to solve the chain jointly and which values to keep.

    Parameters
    ----------
    task
        The subtask decomposition.
    after
        Anchor the test of a contact subtask that follows at least this many subtasks
        with estimates in the cycle (0: never).
    max_cond
        The attempts an estimate may come from (``SegmenterConfig.attempt_max_cond``).
    refine
        The joint refinement's settings, for the refit with the compliance unknown (module
        docstring); None: the joint solve only.
    table_tol
        The plausibility gate's table-line tolerance (m), which a refit must meet too.
    """

    def __init__(
        self,
        task: TaskDecomposition,
        after: int,
        max_cond: float = math.inf,
        refine: RefineConfig | None = None,
        table_tol: float = 3.0e-3,
    ) -> None:
        self.task = task
        self.after = after
        self.max_cond = max_cond
        self.refine = refine if refine is not None and refine.compliance_terms()[1] else None
        self.runs = 0  # solves
        self.failures = 0  # solves that gave nothing (a contact not determined, numerics)
        self.refits = 0  # of them refitted with the compliance unknown
        #: Refits that failed numerically or gave no peg (the joint solve's values stand).
        self.refit_failures = 0
        self.table_tol = table_tol
        self.values: dict[str, float] = {}
        #: The refit's values of the subtasks from ``keep`` on (the current one's), for the
        #: next subtask's tests only: the current subtask's own tests keep its chained
        #: estimate, which its windows (not corrected for the compliance) are tested against.
        self.ahead: dict[str, float] = {}
        self._ahead_of = 0  # the subtask (0-based) whose values ``ahead`` holds
        #: The latest refit's arm compliances (m/N, rad/(N·m)), which the segmenter
        #: corrects its live tests by from the next subtask on (the arm's, kept across
        #: cycles; None: none yet).
        self.learned: tuple[float, float] | None = None
        #: Slides (1-based subtask index) whose rows left the peg undetermined and that the
        #: insertion completed on their valley (core/ident/second_opinion.py).
        self.valley_slides: set[int] = set()

    def reset(self, stream: bool = False) -> None:
        """A new cycle (its geometry may differ): forget the values; a new ``stream`` (perhaps
        another arm): also what was learned."""
        self.values = {}
        self.ahead = {}
        self.valley_slides = set()
        if stream:
            self.learned = None

    def entered(self, index: int) -> None:
        """Subtask ``index`` (0-based) was entered: the refitted values of one it follows
        are kept (its tests are over), those of any other dropped (a retry)."""
        if index > self._ahead_of:
            self.values.update(self.ahead)
        self.ahead = {}

    def due(self, index: int, refit: bool = False) -> bool:
        """Entering, or building the test of, the 0-based subtask ``index``: whether to
        solve first (the joint solve after ``after`` subtasks with estimates; with
        ``refit`` — the rows can be refitted — after one)."""
        subs = self.task.subtasks
        if self.after <= 0 or index >= len(subs) or not subs[index].has_contact:
            return False
        before = sum(1 for s in subs[:index] if s.estimates)
        return before >= (1 if refit and self.refine is not None else self.after)

    def span(self, upto: int) -> int:
        """The subtasks solved jointly when the ones before ``upto`` could be: up to the
        ``after``-th with estimates (peg-in-hole: slide, the insertions — whose angles pin
        L). Later contacts (the seat's, pressed on the bottom) carry the arm's deflection
        under the largest forces, which the joint solve has no compliance for."""
        seen = 0
        for i, s in enumerate(self.task.subtasks[:upto]):
            if s.estimates:
                seen += 1
                if seen >= self.after:
                    return i + 1
        return upto

    def solve(
        self,
        upto: int,
        keep: int,
        accumulators: Accumulators,
        rows: Rows | None = None,
        start: Mapping[str, float] | None = None,
    ) -> dict[str, float]:
        """Solve the chain of the subtasks before ``upto`` (0-based) jointly and keep the
        values of the properties of those before ``keep`` (SI; the current subtask's rows
        inform the earlier ones, its own estimate is re-solved at them); {} when it cannot
        be solved. ``rows``: the recorded rows, when the live tests do not correct the
        pose for the arm's compliance (refitted with it unknown where the force varies,
        from ``start`` — the values substituted so far — and the joint solve's; the
        current subtask's refitted values go to :attr:`ahead`)."""
        self.runs += 1
        subs = self.task.subtasks
        got: dict[str, float] = {}
        if sum(1 for s in subs[:upto] if s.estimates) >= self.after:
            got = joint_values(subs[: self.span(upto)], accumulators, self.max_cond)
        self.ahead = {}
        fit, named = None, self._determined(upto, accumulators) if rows is not None else set()
        if named:
            assert rows is not None
            fit = self._refit(rows(), {**(start or {}), **got}, named)
        if fit is not None:
            got.update((k, v) for k, v in fit.items() if k in named)
            derive(got, named, replace=True)  # from the refitted inputs
            self.ahead = {k: got[k] for s in subs[keep:upto] for k in s.estimates if k in got}
            self._ahead_of = keep
        if not got or not physical(got, self.table_tol):
            # nothing solved, or values no peg and hole have: the ones before stand
            self.failures += 1
            self.ahead = {}
            return {}
        kept = {k: got[k] for s in subs[:keep] for k in s.estimates if k in got}
        self.values.update(kept)
        return kept

    def _determined(self, upto: int, accumulators: Accumulators) -> set[str]:
        """The properties of the subtasks before ``upto`` whose own rows determine them (an
        excited attempt of each contact, as the chained values need), up to the first
        that is not: the later ones' values rest on it (the refit's hole corner after a
        slide whose rocking left the peg undetermined was fitted with the refit's own
        peg, 3 mm off the line the valley's peg puts it on); none without a refit."""
        if self.refine is None:
            return set()
        out: set[str] = set()
        for s in self.task.subtasks[:upto]:
            if not s.fitted:
                continue
            accs = (accumulators.get((s.index, c), ()) for c in s.fitted)
            # the later ones rest on an undetermined one; a slide the insertion completed on
            # its valley (core/ident/valley.py) counts once a subtask after the insertion
            # has rows
            completed = s.index in self.valley_slides and upto > s.index + 1
            if not completed and any(_latest_excited(a, self.max_cond) is None for a in accs):
                break
            out.update(s.estimates)
        return out

    def _refit(
        self, data: Mapping[Contact, np.ndarray], start: Mapping[str, float], named: set[str]
    ) -> dict[str, float] | None:
        """The refinement's values where the force varies enough to determine the
        compliance and they describe a peg and a hole (:func:`physical`), else None; its
        compliances become :attr:`learned`."""
        assert self.refine is not None
        if force_variation((d[:, 5], d[:, 6]) for d in data.values()) < MIN_FORCE_VARIATION:
            return None
        fit = self._bounded_fit(data, start)
        if fit is None:
            return None
        if not physical({k: v for k, v in fit.items() if k in named}, self.table_tol):
            self.refit_failures += 1  # a local minimum no rig has: the joint solve's stand
            return None
        self.refits += 1
        self._learn_from(fit)
        return fit

    def _bounded_fit(
        self, data: Mapping[Contact, np.ndarray], start: Mapping[str, float]
    ) -> dict[str, float] | None:
        """``fit_values`` over the latest ``MAX_REFIT_ROWS`` rows per contact (a bounded
        stall); None without a fit or on numerics (counted in :attr:`refit_failures`)."""
        assert self.refine is not None
        data = {c: d[-MAX_REFIT_ROWS:] for c, d in data.items()}
        try:
            return fit_values(data, self.refine, start)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            self.refit_failures += 1  # numerics: the values before stand
            return None

    def _learn_from(self, fit: Mapping[str, float]) -> None:
        """A refit's compliances become :attr:`learned` where plausible."""
        learned = self._plausible_compliance(fit)
        if learned is not None:
            self.learned = learned

    def reconsider(
        self,
        data: Mapping[Contact, np.ndarray],
        start: Mapping[str, float],
        upto: int,
    ) -> dict[str, float] | None:
        """A second opinion on a refused transition into the 0-based subtask ``upto``:
        the refinement's values from the cycle's rows and the candidate window's, in
        ``data`` (the compliance unknown), when those of the subtasks up to ``upto``
        describe a peg and a hole (:func:`physical`); None otherwise — numerics, or
        values that contradict each other as the window did (a slide taken for the
        insertion). The refusal came from earlier estimates the arm's deflection had
        biased; fitted jointly with the window's rows they need not contradict it."""
        if self.refine is None:
            return None
        fit = self._bounded_fit(data, start)
        if fit is None:
            return None
        named = {k for s in self.task.subtasks[: upto + 1] for k in s.estimates}
        got = {k: v for k, v in fit.items() if k in named}
        derive(got, named, replace=True)
        if not physical(got, self.table_tol):
            return None
        return {**fit, **got}

    def adopt(self, fit: Mapping[str, float], upto: int) -> None:
        """Keep a second opinion's values of the subtasks before the 0-based ``upto`` (the
        one entered) and, where plausible, its compliances (:attr:`learned`)."""
        self.values.update(
            (k, fit[k]) for s in self.task.subtasks[:upto] for k in s.estimates if k in fit
        )
        self.ahead = {}
        self.refits += 1
        self._learn_from(fit)

    def _plausible_compliance(self, fit: Mapping[str, float]) -> tuple[float, float] | None:
        """The refit's (c, c_θ) to correct the live tests by, each estimated one at least 0
        (a compliance is not negative: an estimate below is noise about 0) and at most its
        prior's mean + ``LEARN_PRIOR_SIGMAS`` std; None (keep what was learned before) when
        one is beyond: the correction is kept for the stream, so one refit that went astray
        must not set it."""
        assert self.refine is not None
        priors = self.refine.compliance_terms()[1]
        out = []
        for key in ("arm_compliance", "arm_angular_compliance"):
            v = fit.get(key, 0.0)
            if key in priors:
                mean, sd = priors[key]
                if not v <= mean + LEARN_PRIOR_SIGMAS * sd:
                    return None
                v = max(v, 0.0)
            out.append(v)
        return out[0], out[1]


def physical(values: Mapping[str, float], table_tol: float) -> bool:
    """A positive peg width and length, and none of the plausibility gate's contradictions
    (core/ident/plausibility.py) among ``values`` themselves."""
    if any(values.get(k, 1.0) <= 0.0 for k in ("peg_width", "peg_length")):
        return False
    return implausible(values, {}, table_tol) is None


class Block:
    """One fitted contact's accumulator as terms of the joint least squares: its rows'
    sum of squares is ‖A θ + B (q − q0) + c‖² (weighted by 1/σ), A = [R; 0],
    B = [−∂z/∂q; G½ columns of q], c = [−z0; G½ column of τ]."""

    def __init__(self, spec: SubtaskSpec, model: ContactModel, acc: LSAccumulator) -> None:
        self.spec, self.model, self.acc = spec, model, acc
        r = np.array(acc.r)
        z = np.array(acc.z)
        lam, vec = np.linalg.eigh(acc.gram)
        tail = (vec * np.sqrt(np.maximum(lam, 0.0))).T  # ‖tail·v‖² = vᵀ G v
        p, m = acc.p, acc.m
        self.a = np.vstack((r, np.zeros((m + 1, p))))
        self.bq = np.vstack((-z[:, 1:], tail[:, 1:]))
        self.c = np.concatenate((-z[:, 0], tail[:, 0]))
        self.q0 = np.asarray(acc.q0, float)
        dof = max(acc.n - acc.p, 1)
        self.weight = 1.0 / math.sqrt(max(float(acc.gram[0, 0]) / dof, 1e-24))

    def residuals(self, theta: np.ndarray, q: tuple[float, ...]) -> np.ndarray:
        f = self.a @ theta + self.c
        if q:
            f = f + self.bq @ (np.asarray(q, float) - self.q0)
        return self.weight * f


def joint_values(
    specs: Sequence[SubtaskSpec], accumulators: Accumulators, max_cond: float = math.inf
) -> dict[str, float]:
    """The properties of ``specs`` (SI) from the joint least squares of their contacts'
    accumulators (module docstring), starting from the chained solution; {} when a contact
    has no excited attempt or the chain cannot be solved."""
    blocks: list[Block] = []
    for spec in specs:
        for c in spec.fitted:
            acc = _latest_excited(accumulators.get((spec.index, c), ()), max_cond)
            if acc is None:
                return {}
            blocks.append(Block(spec, MODELS[c], acc))
    return solve_blocks(blocks)


def solve_blocks(blocks: Sequence[Block]) -> dict[str, float]:
    """The joint least squares of ``blocks`` (in chain order) from the chained solution:
    the properties, {} when the chain cannot be solved."""
    if not blocks:
        return {}
    x0 = _chained(blocks)
    if x0 is None:
        return {}
    x = x0
    for _ in range(_STEPS):
        f, jac, _values = _linearised(blocks, x)
        step, *_ = np.linalg.lstsq(jac, -f, rcond=None)
        x = x + step
    if not np.all(np.isfinite(x)):
        return {}
    return _linearised(blocks, x)[2]


#: Gauss–Newton steps of the joint solve: the rows are linear in every θ and property but
#: for w, L from the slide's (M, a, b) (c_x = (a − M b)/(1 + M²)), so from the chained start
#: one step leaves an error of second order (δM·δb ≈ 10⁻⁷ m).
_STEPS = 1


def _linearised(
    blocks: Sequence[Block], x: np.ndarray
) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """The weighted residuals at x, their Jacobian and the properties. Each block's rows
    are linear in its θ and in the properties q it substitutes (A θ + B (q − q0) + c), so
    the Jacobian is A for its own θ and B ∂q/∂x for the earlier ones; ∂q/∂x follows the
    chain through each contact's θ → properties map (central differences of that map
    only: a few scalar evaluations)."""
    n = x.size
    val: dict[str, float] = {}
    grad: dict[str, np.ndarray] = {}
    fs, rows = [], []
    at = 0
    for b in blocks:
        p = b.acc.p
        th = x[at : at + p]
        needs = b.model.needs
        q = tuple(val[k] for k in needs)
        f = b.residuals(th, q)
        j = np.zeros((f.size, n))
        j[:, at : at + p] = b.weight * b.a
        if needs:
            dq = np.array([grad[k] for k in needs])  # m × n
            j += b.weight * (b.bq @ dq)
        fs.append(f)
        rows.append(j)
        props, dprops = _props_jacobian(b.model, th, q)
        for i, key in enumerate(b.model.estimates):
            val[key] = props[i]
            g = np.zeros(n)
            g[at : at + p] = dprops[i, :p]
            if needs:
                g += dprops[i, p:] @ np.array([grad[k] for k in needs])
            grad[key] = g
        derive(val, b.spec.estimates)
        at += p
    return np.concatenate(fs), np.vstack(rows), val


def _props_jacobian(
    model: ContactModel, theta: np.ndarray, q: tuple[float, ...]
) -> tuple[tuple[float, ...], np.ndarray]:
    """The contact's properties at (θ, q) and their partial derivatives by [θ, q]."""
    assert model.to_props is not None
    base = [float(v) for v in theta] + list(q)
    p = len(theta)

    def props(v: list[float]) -> tuple[float, ...]:
        assert model.to_props is not None
        return tuple(float(u) for u in model.to_props(tuple(v[:p]), tuple(v[p:])))

    out = props(base)
    d = np.empty((len(out), len(base)))
    for i, v in enumerate(base):
        h = 1e-7 * max(abs(v), 1e-3)
        up, dn = list(base), list(base)
        up[i] += h
        dn[i] -= h
        d[:, i] = (np.array(props(up)) - np.array(props(dn))) / (2.0 * h)
    return out, d


def _latest_excited(accs: Sequence[LSAccumulator], max_cond: float) -> LSAccumulator | None:
    """As ``combined_values``: the latest attempt that is solved and excited."""
    for acc in reversed(accs):
        if acc.theta(acc.q0) is not None and acc.excited(max_cond):
            return acc
    return None


def _chained(blocks: Sequence[Block]) -> np.ndarray | None:
    """The chained solution: each block solved at the properties before it."""
    val: dict[str, float] = {}
    out = []
    for b in blocks:
        try:
            q = tuple(val[k] for k in b.model.needs)
        except KeyError:
            return None
        th = b.acc.theta(q)
        if th is None:
            return None
        out.append(np.array(th))
        assert b.model.to_props is not None
        val.update(zip(b.model.estimates, b.model.to_props(th, q), strict=True))
    return np.concatenate(out)

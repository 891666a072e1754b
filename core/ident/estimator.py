"""Combined estimates over all accepted samples, with covariance (paper §III-A steps 5–6).

:class:`LSAccumulator` is recursive least squares in square-root form: each accepted row
[φ | τ, ∂τ/∂q] is rotated into an upper-triangular R with Givens rotations (O(p²) per row,
plain floats), so the solution is *exactly* the batch least-squares solution over all rows
(no forgetting, no prior — the constant-state Kalman filter's limit without its prior), and
it stays sound on ill-conditioned rows where normal equations would square the condition.

Substitution (step 6): a subtask's rows use the earlier properties q frozen at entry; the
extra right-hand sides ∂τ/∂q give ∂θ̂/∂q = R⁻¹ Qᵀ ∂τ/∂q, so the estimate can be moved to the
latest q (exact when τ is linear in q) and the earlier estimates' uncertainty propagates into
later properties (delta method). :func:`combine` builds all properties this way.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from itertools import chain
from typing import Any, cast

import numpy as np
from scipy.stats import chi2

from propid.core.model.properties import Contact
from propid.core.model.regressors import DERIVED, MODELS, derive
from propid.core.model.task import TaskDecomposition

#: Left-over parts an accumulator holds before it sums them into its Gram matrix (the
#: memory of a long trial stays bounded when nothing reads it).
_LEFT_MAX = 256


class LSAccumulator:
    """Exact recursive least squares τ = φ·θ over every row added (square-root form).

    Rows are queued and folded into the triangular factor in blocks (a Householder QR of
    [R | Qᵀτ | Qᵀ∂τ/∂q] stacked over the new rows, ``block`` rows at a time and before any
    read), which is the same exact least squares as a row-by-row Givens update, cheaper.
    """

    __slots__ = (
        "p",
        "m",
        "q0",
        "_r",
        "_z",
        "_rss",
        "n",
        "attempts",
        "_pending",
        "block",
        "_cond_min",
        "_solved",
        "_gram",
        "_left",
    )

    def __init__(self, p: int, q0: Sequence[float] = (), block: int = 64) -> None:
        self.p = p
        self.m = len(q0)
        self.q0 = tuple(float(v) for v in q0)
        self._r = [[0.0] * p for _ in range(p)]
        self._z = [[0.0] * (1 + self.m) for _ in range(p)]
        self._rss = 0.0
        self.n = 0
        self.attempts = 1  # how many attempts' rows this holds (merged() sums them)
        self._pending: list[tuple[float, ...]] = []
        self.block = block
        self._cond_min = math.inf  # smallest cond() seen (excited() is monotone)
        self._solved: tuple[Any, ...] | None = None  # (n, R⁻¹, Cov, ∂θ̂/∂q) of solve()
        #: Gram matrix of [τ | ∂τ/∂q]'s part orthogonal to Φ's columns, (1 + m)²: the
        #: residual sum of squares at properties q is [1; q − q0]ᵀ G [1; q − q0]; the folds'
        #: left-over parts are summed into it when it is read or ``_LEFT_MAX`` are held.
        self._gram = np.zeros((1 + self.m, 1 + self.m))
        self._left: list[Any] = []

    def copy(self) -> LSAccumulator:
        """An independent accumulator with the same rows and fold state: reading it (which
        folds its pending rows and sums the Gram matrix's parts) leaves this one's fold
        schedule, and so its later bits, as they were (``EstimateStore.estimates``)."""
        out = LSAccumulator.__new__(LSAccumulator)
        out.p, out.m, out.q0 = self.p, self.m, self.q0
        out._r = [list(ri) for ri in self._r]
        out._z = [list(zi) for zi in self._z]
        out._rss, out.n, out.attempts = self._rss, self.n, self.attempts
        out._pending = list(self._pending)
        out.block, out._cond_min, out._solved = self.block, self._cond_min, self._solved
        out._gram = self._gram.copy()
        out._left = list(self._left)
        return out

    def add(self, phi: Sequence[float], tau: float, dtau: Sequence[float] = ()) -> None:
        """Queue one row [φ | τ, ∂τ/∂q]; folded into the factor in blocks."""
        pend = self._pending
        pend.append((*phi, tau, *dtau))
        self.n += 1
        self._solved = None
        if len(pend) >= self.block:
            self._fold()

    def add_row(self, row: tuple[float, ...]) -> None:
        """``add`` for a caller holding the whole row (φ..., τ, ∂τ/∂q...) as one tuple."""
        pend = self._pending
        pend.append(row)
        self.n += 1
        self._solved = None
        if len(pend) >= self.block:
            self._fold()

    def _fold(self) -> None:
        pend = self._pending
        if not pend:
            return
        if len(pend) <= 8:  # a few rows: Givens rotations in plain floats beat numpy's QR
            for row in pend:
                self._givens(row)
            pend.clear()
            return
        p = self.p
        # [R | z] stacked over the new rows (more than 8, so at least p + 1 rows and the
        # factor's row p exists), then the R of its QR (LAPACK geqrf).
        k = p + 1 + self.m
        n = p + len(pend)
        top = [ri + zi for ri, zi in zip(self._r, self._z, strict=True)]
        flat = chain(chain.from_iterable(top), chain.from_iterable(pend))
        a = np.fromiter(flat, float, n * k).reshape(n, k)
        r = cast(np.ndarray, np.linalg.qr(a, mode="r"))  # the stubs type mode="r" as QRResult
        top = r[: p + 1].tolist()
        self._r = [[0.0] * i + top[i][i:p] for i in range(p)]
        self._z = [top[i][p:] for i in range(p)]
        self._rss += top[p][p] ** 2
        self._left.append(r[p:, p:].copy())  # the rows' part outside Φ's columns
        pend.clear()
        if len(self._left) >= _LEFT_MAX:
            self._sum_left()

    def _givens(self, full: tuple[float, ...]) -> None:
        """Rotate one row [φ | τ, ∂τ/∂q] into the factor; its left-over τ adds to SS_res."""
        p = self.p
        row = list(full[:p])
        rhs = list(full[p:])
        r, z, k1 = self._r, self._z, 1 + self.m
        for i in range(p):
            xi = row[i]
            if xi == 0.0:
                continue
            ri = r[i]
            rii = ri[i]
            h = math.hypot(rii, xi)
            c, s = rii / h, xi / h
            ri[i] = h
            for j in range(i + 1, p):
                a, b = ri[j], row[j]
                ri[j] = c * a + s * b
                row[j] = c * b - s * a
            zi = z[i]
            for k in range(k1):
                a, b = zi[k], rhs[k]
                zi[k] = c * a + s * b
                rhs[k] = c * b - s * a
        self._rss += rhs[0] * rhs[0]
        self._left.append(rhs)
        if len(self._left) >= _LEFT_MAX:
            self._sum_left()

    @property
    def r(self) -> list[list[float]]:
        """The p×p upper-triangular factor R (ΦᵀΦ = RᵀR)."""
        self._fold()
        return self._r

    @property
    def z(self) -> list[list[float]]:
        """Qᵀ[τ | ∂τ/∂q], p rows of 1 + m."""
        self._fold()
        return self._z

    @property
    def rss(self) -> float:
        """SS_res of the least-squares fit over all rows."""
        self._fold()
        return self._rss

    @property
    def gram(self) -> np.ndarray:
        """The (1 + m)² Gram matrix G of [τ | ∂τ/∂q] outside Φ's columns: the fit's SS_res
        with the rows moved to properties q is [1; q − q0]ᵀ G [1; q − q0] (τ linear in q)."""
        self._fold()
        self._sum_left()
        return self._gram

    def _sum_left(self) -> None:
        """Add the held left-over parts to the Gram matrix (Gram matrices add)."""
        if not self._left:
            return
        rows = [v for v in self._left if isinstance(v, list)]  # single Givens rows
        parts = [v for v in self._left if not isinstance(v, list)]  # QR tails
        if rows:
            parts.append(np.array(rows, float))
        a = np.vstack(parts)
        self._gram += a.T @ a
        self._left = []

    def _z_at(self, q: Sequence[float] | None) -> list[float]:
        """Qᵀτ moved to the properties q (τ linear in q: exact)."""
        if q is None or self.m == 0:
            return [zi[0] for zi in self.z]
        dq = [float(a) - b for a, b in zip(q, self.q0, strict=True)]
        return [zi[0] + sum(zi[k + 1] * dq[k] for k in range(self.m)) for zi in self.z]

    def solve(self, q: Sequence[float] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(θ̂, Cov θ̂ = s²(RᵀR)⁻¹ with s² = SS_res/(n−p), ∂θ̂/∂q); raises ValueError if
        rank-deficient or n ≤ p. R⁻¹, Cov and ∂θ̂/∂q do not depend on q: they are kept until
        a row is added (fresh copies returned)."""
        fac = self._solved
        if fac is None or fac[0] != self.n:
            fac = self._solved = (self.n, *self._factor())
        rinv = fac[1]
        if rinv is None:
            raise ValueError("rank-deficient or too few rows")
        theta = rinv @ np.array(self._z_at(q))
        return theta, fac[2].copy(), fac[3].copy()

    def _factor(self) -> tuple[Any, Any, Any]:
        """(R⁻¹, Cov θ̂, ∂θ̂/∂q), or Nones if rank-deficient or n ≤ p."""
        rows = self.r
        d = [abs(ri[i]) for i, ri in enumerate(rows)]
        tol = 1e-12 * max(max(d), 1e-300)
        if self.n <= self.p or not all(v > tol for v in d):
            return None, None, None
        r = np.array(rows)
        rinv = _back(r, np.eye(self.p))
        s2 = self.rss / (self.n - self.p)
        cov = s2 * (rinv @ rinv.T)
        dq = rinv @ np.array([zi[1:] for zi in self.z]) if self.m else np.zeros((self.p, 0))
        return rinv, cov, dq

    def theta(self, q: Sequence[float] | None = None) -> tuple[float, ...] | None:
        """θ̂ only (plain floats, back substitution); None if rank-deficient or n ≤ p."""
        p = self.p
        if self.n <= p:
            return None
        r = self.r
        big = 0.0
        for i in range(p):
            a = abs(r[i][i])
            if a > big:
                big = a
        z = self._z_at(q)
        x = [0.0] * p
        for i in range(p - 1, -1, -1):
            rii = r[i][i]
            if not abs(rii) > 1e-12 * big:
                return None
            ri = r[i]
            x[i] = (z[i] - sum(ri[j] * x[j] for j in range(i + 1, p))) / rii
        return tuple(x)

    def cond(self) -> float:
        """2-norm condition number of the column-scaled factor R (= of the column-scaled Φ
        over all rows, the window excitation measure of acceptance.py applied to the whole
        attempt); inf when n ≤ p or a column is zero."""
        if self.n <= self.p:
            return math.inf
        r = np.array(self.r)
        norms = np.sqrt((r * r).sum(axis=0))
        if not min(norms.tolist()) > 0.0:
            return math.inf
        # numpy.linalg.cond(x) is s[0] / s[-1] of this SVD (same bits, less overhead)
        sv = np.linalg.svd(r / norms, compute_uv=False).tolist()
        if sv[-1] == 0.0:
            return math.inf
        c = sv[0] / sv[-1]
        return c if math.isfinite(c) else math.inf

    def excited(self, max_cond: float) -> bool:
        """The attempt's rows determine every parameter: ``cond() ≤ max_cond`` now or at
        any earlier read (rows only add information, so once excited it stays so; cond()
        is then not recomputed). A straight, unrocked slide (the paper's accidental slide)
        is not: sin θ and cos θ are then almost constant, collinear with the intercept."""
        if self.p <= 1 or self._cond_min <= max_cond:
            return True
        c = self.cond()
        if c < self._cond_min:
            self._cond_min = c
        return c <= max_cond

    def merged(self, others: Sequence[LSAccumulator], q: Sequence[float]) -> LSAccumulator:
        """One accumulator over self's and others' rows, all moved to properties q (exact
        stacked least squares when τ is linear in q)."""
        out = LSAccumulator(self.p, q)
        for acc in (self, *others):
            z = acc._z_at(q)
            for i in range(acc.p):
                out.add(acc.r[i], z[i], acc.z[i][1:])
            out.n += acc.n - acc.p
            out._rss += acc.rss
            # its orthogonal part, moved to q: [1; q' − q0] = T [1; q' − q]
            t = np.eye(1 + acc.m)
            t[1:, 0] = np.asarray(q, float) - np.asarray(acc.q0, float)
            out._gram += t.T @ acc.gram @ t
        out.attempts = sum(a.attempts for a in (self, *others))
        return out


def _back(r: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve R x = b for upper-triangular R (b a vector or a matrix), back substitution."""
    x = np.array(b, dtype=float)
    for i in range(r.shape[0] - 1, -1, -1):
        x[i] = (x[i] - r[i, i + 1 :] @ x[i + 1 :]) / r[i, i]
    return x


_CHI2: dict[tuple[float, int], float] = {}


def _chi2_limit(prob: float, dof: int) -> float:
    key = (prob, dof)
    if key not in _CHI2:
        _CHI2[key] = float(chi2.ppf(1.0 - prob, dof))
    return _CHI2[key]


@dataclass(frozen=True)
class PropertyEstimate:
    """One property's combined estimate (SI), its std and where it came from."""

    value: float
    std: float
    n: int
    subtask: str
    attempts: int


@dataclass
class Estimates:
    """Every identified property; ``to_dict()`` → ``{KEY: {"value", "std", ...}}`` (SI)."""

    properties: dict[str, PropertyEstimate] = field(default_factory=dict)
    dropped_attempts: int = 0

    def values(self) -> dict[str, float]:
        return {k: v.value for k, v in self.properties.items()}

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {
            k: {
                "value": e.value,
                "std": e.std,
                "n": e.n,
                "subtask": e.subtask,
                "attempts": e.attempts,
            }
            for k, e in self.properties.items()
        }


def _jac(f: Any, x: np.ndarray, *args: Any) -> np.ndarray:
    """Central-difference Jacobian of a tuple-valued f(x, *args), shape (len f, len x)."""
    f0 = np.asarray(f(tuple(x), *args), dtype=float)
    jac = np.zeros((f0.size, x.size))
    for i in range(x.size):
        h = 1e-6 * max(abs(float(x[i])), 1e-3)
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        jac[:, i] = (np.asarray(f(tuple(xp), *args)) - np.asarray(f(tuple(xm), *args))) / (2 * h)
    return jac


def pool(
    attempts: Sequence[LSAccumulator],
    q: Sequence[float],
    consistency_prob: float,
    max_cond: float = math.inf,
) -> tuple[LSAccumulator | None, int, int]:
    """Pool the attempts' accumulators that agree with the latest excited one.

    The reference is the latest attempt that is solvable and excited (``cond() ≤
    max_cond``): an unexcited attempt (a straight slide) never decides the estimate on its
    own. Every other attempt, earlier or later, is merged when its estimate is consistent
    with the pool so far (Mahalanobis d² ≤ χ²_p quantile at 1 − consistency_prob; an
    unexcited attempt's large covariance restricts the test to the directions its rows
    determine), else dropped. No excited attempt: (None, 0, 0) — not identified.
    Returns (pooled, attempts pooled, attempts dropped).
    """
    usable = []
    for acc in attempts:
        try:
            usable.append((acc, acc.solve(q)))
        except ValueError:
            continue
    ref = next((i for i in range(len(usable) - 1, -1, -1) if usable[i][0].excited(max_cond)), None)
    if ref is None:
        return None, 0, 0
    pooled, (t1, c1, _) = usable[ref]
    if len(usable) == 1:
        return pooled, pooled.attempts, 0
    dropped = 0
    limit = _chi2_limit(consistency_prob, pooled.p)
    others = list(reversed(usable[:ref])) + usable[ref + 1 :]
    for acc, (t2, c2, _) in others:
        d = t1 - t2
        try:
            d2 = float(d @ np.linalg.solve(c1 + c2, d))
        except np.linalg.LinAlgError:
            d2 = math.inf if np.any(d != 0) else 0.0
        if d2 <= limit or not np.any(d):
            pooled = pooled.merged([acc], q)
            t1, c1, _ = pooled.solve(q)
        else:
            dropped += acc.attempts
    return pooled, pooled.attempts, dropped


def combined_values(
    task: TaskDecomposition,
    accumulators: Mapping[tuple[int, Contact], Sequence[LSAccumulator]],
    memo: dict[tuple[int, Contact], tuple[Any, tuple[float, ...] | None]] | None = None,
    max_cond: float = math.inf,
    upto: int | None = None,
    anchored: Mapping[str, float] | None = None,
) -> dict[str, float]:
    """Property values only (no uncertainty), fast: each (subtask, contact) uses its latest
    attempt that can be solved and is excited (``cond() ≤ max_cond``; never a blind merge of
    attempts, never an unexcited straight slide). For substitution during segmentation;
    :func:`combine` gives the reported, consistency-pooled estimates.
    ``memo`` (a dict kept by the caller, of properties by accumulator state and q) skips
    re-solving unchanged accumulators; ``upto``
    (a 1-based subtask index) stops after that subtask (later values depend on earlier ones
    only, so the values returned are the same). ``anchored`` values (core/ident/anchor.py)
    replace a subtask's own as soon as it is solved, so later subtasks use them."""
    val: dict[str, float] = {}
    for spec in task.subtasks:
        if upto is not None and spec.index > upto:
            break
        for c in spec.fitted:
            accs = accumulators.get((spec.index, c))
            if not accs:
                continue
            model = MODELS[c]
            try:
                q = tuple([val[k] for k in model.needs])
            except KeyError:  # an earlier property is not known yet
                continue
            slot = (spec.index, c)
            last = accs[-1]
            stamp = (len(accs), last, last.n, q)  # the object itself: no id reuse
            hit = memo.get(slot) if memo is not None else None
            if hit is not None and hit[0] == stamp:
                props = hit[1]
            else:
                theta = None
                for acc in reversed(accs):
                    theta = acc.theta(q)
                    if theta is not None and acc.excited(max_cond):
                        break
                    theta = None
                assert model.to_props is not None
                props = None if theta is None else model.to_props(theta, q)
                if memo is not None:  # the properties, for this stamp (q included)
                    memo[slot] = (stamp, props)
            if props is not None:
                val.update(zip(model.estimates, props, strict=True))
        derive(val, spec.estimates)
        if anchored:
            val.update((k, anchored[k]) for k in spec.estimates if k in anchored)
    return val


#: Sensitivities of a property to each source's estimation error ε_src.
_Sens = dict[tuple[int, Contact], np.ndarray]


def combine(
    task: TaskDecomposition,
    accumulators: Mapping[tuple[int, Contact], Sequence[LSAccumulator]],
    consistency_prob: float = 1e-3,
    max_cond: float = math.inf,
) -> Estimates:
    """All properties from the subtasks' accumulators, in task order, with substitution and
    first-order propagation of the earlier estimates' uncertainty (docs/model.md, paper
    §III-A step 6). Attempts are pooled by :func:`pool` (an unexcited attempt never decides
    alone)."""
    val: dict[str, float] = {}
    sens: dict[str, _Sens] = {}
    cov_src: dict[tuple[int, Contact], np.ndarray] = {}
    out = Estimates()
    for spec in task.subtasks:
        for c in spec.fitted:
            accs = accumulators.get((spec.index, c), ())
            if accs and all(k in val for k in MODELS[c].needs):
                pooled, used, dropped = pool(
                    accs, tuple(val[k] for k in MODELS[c].needs), consistency_prob, max_cond
                )
                out.dropped_attempts += dropped
                if pooled is not None:
                    src = (spec.index, c)
                    _fitted(src, pooled, used, spec.name, val, sens, cov_src, out)
        for key in spec.estimates:
            if key in DERIVED and key not in val and all(k in val for k in DERIVED[key][0]):
                _derived(key, spec.name, val, sens, out)
    for key, e in out.properties.items():
        var = sum(float(row @ cov_src[sk] @ row) for sk, row in sens[key].items())
        out.properties[key] = PropertyEstimate(
            e.value, math.sqrt(max(var, 0.0)), e.n, e.subtask, e.attempts
        )
    return out


def _fitted(
    src: tuple[int, Contact],
    pooled: LSAccumulator,
    used: int,
    subtask: str,
    val: dict[str, float],
    sens: dict[str, _Sens],
    cov_src: dict[tuple[int, Contact], np.ndarray],
    out: Estimates,
) -> None:
    """The properties of one fitted contact at the substituted values, and their
    sensitivities: d prop = (Jθ ∂θ̂/∂q + Jq) dq + Jθ ε_src, dq = Σ S_q[src'] ε_src'."""
    model = MODELS[src[1]]
    q = tuple(val[k] for k in model.needs)
    theta, cov, dth_dq = pooled.solve(q)
    cov_src[src] = cov
    fp = model.to_props
    assert fp is not None
    props = fp(tuple(theta), q)
    jt = _jac(fp, theta, q)
    jq = _jac(lambda qq, t, f=fp: f(t, qq), np.array(q, dtype=float), tuple(theta)) if q else None
    for i, key in enumerate(model.estimates):
        s: _Sens = {src: jt[i].copy()}
        if jq is not None:
            g = jt[i] @ dth_dq + jq[i]
            for j, k in enumerate(model.needs):
                for sk, row in sens[k].items():
                    s[sk] = s.get(sk, 0.0) + g[j] * row
        val[key] = float(props[i])
        sens[key] = s
        out.properties[key] = PropertyEstimate(float(props[i]), 0.0, pooled.n, subtask, used)


def _derived(
    key: str, subtask: str, val: dict[str, float], sens: dict[str, _Sens], out: Estimates
) -> None:
    """A derived property (e.g. the hole width from ρ, α, β, M) and its sensitivities."""
    inputs, fn = DERIVED[key]
    x = np.array([val[k] for k in inputs])
    jx = _jac(lambda t, f=fn: (f(*t),), x)[0]
    s: _Sens = {}
    for j, k in enumerate(inputs):
        for sk, row in sens[k].items():
            s[sk] = s.get(sk, 0.0) + jx[j] * row
    val[key] = float(fn(*x))
    sens[key] = s
    base = out.properties[inputs[0]]
    out.properties[key] = PropertyEstimate(val[key], 0.0, base.n, subtask, base.attempts)

"""Moving-window least squares τ = Φ θ (paper §III-A steps 2–3, eq. 5–7), O(p²) add/drop.

The segmenter fits every hypothesis over the last n samples at every 50 Hz step. Re-solving
each window (``numpy.linalg.lstsq``, the paper's computation) costs O(n p²) plus numpy's
per-call overhead; here the newest row is added to, and the oldest dropped from, running sums
of a *centred, whitened* copy of the rows in O(p²), then a p×p Cholesky factor (p³/6 flops,
tiny for p ≤ 6) gives θ̂, R² and σ.

Numerics (MODEL.md, "Segmentation tests"):

- Intercept. A column exactly constant and non-zero over the window (the ``1`` of the slide
  regression [X, 1, −sin θ, −cos θ], or φ = [1] of the single-unknown σ test) is handled
  exactly: the other columns are fitted centred on the window mean and the intercept follows
  from the means. Centring removes the near-collinearity of cos θ (almost constant over a
  window) with the constant column, the dominant ill-conditioning of the slide regression.
  With φ = [1], θ̂ is the window mean and σ the window std with n − 1 degrees of freedom.
- Centred updates. The window-centred Gram matrix is updated directly (a sliding Welford
  formula) and the reference row follows the window mean, so no sum ever carries the mean.
- Whitening. The fitted columns are used in coordinates z = (φ − φ̄) T with T upper
  triangular and the centred Gram matrix C of z ≈ I, so the normal equations are solved on a
  well-conditioned matrix (centred sin θ and cos θ are themselves nearly collinear). Each
  step factors C = L Lᵀ for the solve; when C has drifted from I (a pivot of L outside
  [1/2, 2]) T ← T L⁻ᵀ makes it I again, so T never goes stale. Without a constant column,
  T whitens the raw Gram matrix at each refactorisation and the uncentred equations
  (conditioning of Φ itself, e.g. [cos θ, sin θ]) are solved by Cholesky.
- SS_res is the Schur complement c_ττ − c_Jτᵀ C_JJ⁻¹ c_Jτ of the whitened, centred Gram
  matrix, never the raw τᵀτ − θᵀΦᵀτ: exact data gives SS_res ≈ 0 and R² = 1. Its relative
  error is ~1e-15/(1 − R²) (R² itself ~1e-15 absolute), so when 1 − R² < 1e-5 it is summed
  directly from the window's rows at θ̂ instead (O(n p), exact data and near-exact fits
  only). Without a constant column SS_res = (centred part) + n (τ̄ − φ̄ᵀθ)².
- Refactorisation. Every ``refactor_every`` samples (default window // 2) the means, T and
  the Gram matrix are recomputed from the ring buffer (numpy, O(n p²); the rows are whitened
  before their Gram matrix is formed), bounding the slow rounding drift of T and the sums
  over days of streaming; a constant column that changes triggers one at once.
- Speed: the add/drop/solve step is straight-line float code generated once per
  (p, intercept column); numpy's per-call overhead would dominate at p ≤ 6.

Measured on realistic slide windows (cond of the column-scaled Φ 1e3–1e4): equal to batch
lstsq to ≤ 2e-10 relative in θ, 1e-12 in R² (bench/rls_speed.py, tests).

Rank-deficient windows — two constant columns, an all-zero column, fitted columns that are
numerically constant or whose column-scaled condition number exceeds ~1e7, or a whitened
pivot below 1e-10 of the mean — give NaN θ, R², σ and SS_res, and ``cond = inf``.

Bad rows (wrong length, non-numeric, non-finite or |value| > 1e100, which would overflow the
squares) are rejected: not added, counted in ``rejected`` with ``last_reason``, and ``update``
returns None for that call. The window is otherwise unaffected.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cache
from itertools import chain

import numpy as np

from propid.core.errors import ConfigError

#: Largest accepted |value| in a row: squares and cross products stay far from overflow.
_BIG = 1e100
#: A pivot of the whitened system below this fraction of its mean diagonal: rank-deficient.
_PIVOT_TOL = 1e-10
#: Smallest Cholesky pivot of the column-scaled Gram matrix that whitening accepts
#: (condition number of the fitted columns up to ~1e7); below it the window is deficient.
_WHITEN_TOL = 1e-14
#: A fitted column with centred Σ d² below this fraction of n·mean² is numerically constant.
_CONST_TOL = 1e-24
#: Below this 1 − R² the Schur-complement SS_res loses more than ~1e-10 relative: it is then
#: summed directly from the window's rows (``_direct_ss``).
_CANCEL = 1e-5
#: Singular-value ratio below which ``cond`` reports inf rather than a rounding artefact.
_SV_TOL = 1e-15

_NAN = math.nan
_DEFICIENT = "deficient"
_hypot = math.hypot
_add_reduce = np.add.reduce


@dataclass(frozen=True, slots=True)
class WindowFit:
    """Least-squares fit over one full window (paper eq. 6–7, MODEL.md).

    ``theta`` in the regressors' order; ``r2`` = 1 − SS_res/SS_tot with SS_tot centred on the
    window mean of τ (NaN when SS_tot == 0); ``sigma`` = sqrt(SS_res / (n − p)) (0.0 when
    p == n), in τ's unit. ``cond`` (a property: computed on first access with one small SVD,
    ~20 µs, then cached) is the 2-norm condition number of the column-scaled window Φ, the
    excitation measure — inf when rank-deficient.
    """

    theta: tuple[float, ...]
    r2: float
    sigma: float
    ss_res: float
    ss_tot: float
    n: int
    #: The window's rows (φ..., τ) in ring order, kept for ``cond``; None if not available.
    _rows: tuple[tuple[float, ...], ...] | None = field(default=None, repr=False, compare=False)
    _cond: float = field(default=_NAN, repr=False, compare=False)

    @property
    def cond(self) -> float:
        """Condition number of the column-scaled window Φ (lazy, cached)."""
        c = self._cond
        if c != c:  # NaN: not computed yet
            rows = self._rows
            c = _scaled_cond(rows, len(self.theta)) if rows else math.inf
            object.__setattr__(self, "_cond", c)
        return c


class WindowedLS:
    """Sliding-window least squares over the last ``window`` rows (φ, τ).

    ``update(phi, tau)`` adds the newest row and drops the oldest once the window is full;
    it returns a :class:`WindowFit` for every full window and None otherwise (still filling,
    or a rejected row). It never raises on data. ``refactor_every`` (default window // 2):
    samples between recomputations of the sums from the ring buffer.
    """

    def __init__(self, n_params: int, window: int = 30, refactor_every: int | None = None) -> None:
        if not _is_int(n_params) or n_params < 1:
            raise ConfigError("n_params", "an integer >= 1", n_params)
        if not _is_int(window) or window < n_params:
            raise ConfigError("window", f"an integer >= n_params ({n_params})", window)
        if refactor_every is None:
            refactor_every = max(1, int(window) // 2)
        if not _is_int(refactor_every) or refactor_every < 1:
            raise ConfigError("refactor_every", "an integer >= 1, or None", refactor_every)
        self._p = int(n_params)
        self._n = int(window)
        self._every = int(refactor_every)
        self._rejected = 0
        self._last_reason: str | None = None
        self.reset()

    # -- state -------------------------------------------------------------------------

    def reset(self) -> None:
        """Empty the window (the rejected-row count is kept)."""
        self._rows: list[tuple[float, ...]] = []  # (φ..., τ); a ring buffer once full
        self._head = 0  # slot of the oldest row once full
        self._state: list[float] = []  # kernel state: whitened centred Gram, means, T
        self._mode: int | str | None = None  # intercept column, None (none) or _DEFICIENT
        self._const: tuple[int, ...] = ()  # columns that must stay equal to _ref
        self._ref: tuple[float, ...] = ()
        self._step: Callable[..., tuple[list[float], WindowFit]] | None = None
        self._ctx: tuple[float, ...] = ()
        self._since = 0

    @property
    def full(self) -> bool:
        """True once the window holds ``window`` rows."""
        return len(self._rows) == self._n

    @property
    def n_params(self) -> int:
        return self._p

    @property
    def window(self) -> int:
        return self._n

    @property
    def rejected(self) -> int:
        """Rows refused by ``update`` since construction (``reset`` keeps the count)."""
        return self._rejected

    @property
    def last_reason(self) -> str | None:
        """Why the most recently refused row was refused (None if none was)."""
        return self._last_reason

    # -- stepping ----------------------------------------------------------------------

    def update(self, phi: Sequence[float], tau: float) -> WindowFit | None:
        """Add row (φ, τ), drop the oldest when full; the fit of a full window, else None."""
        try:
            row = (*map(float, phi), float(tau))
        except (TypeError, ValueError, OverflowError):
            return self._reject("non-numeric row or tau")
        if len(row) != self._p + 1:
            return self._reject(f"row has {len(row) - 1} regressors, expected {self._p}")
        return self.update_row(row)

    def update_row(self, row: tuple[float, ...]) -> WindowFit | None:
        """``update`` for a caller that already holds the row as a tuple (φ..., τ) of
        ``n_params + 1`` floats (the segmenter); non-finite or huge values are still refused."""
        if not _hypot(*row) <= _BIG:  # NaN, ±inf or a huge value
            return self._reject("non-finite or out-of-range value (|x| > 1e100)")
        rows = self._rows
        if len(rows) < self._n:
            rows.append(row)
            if len(rows) < self._n:
                return None
            return self._refactor()
        h = self._head
        self._head = h + 1 if h + 1 < self._n else 0
        old = rows[h]
        rows[h] = row
        self._since += 1
        if self._const:
            ref = self._ref
            for j in self._const:
                if row[j] != ref[j]:
                    return self._refactor()
        if self._since >= self._every:
            return self._refactor()
        if self._step is None:
            if self._mode == _DEFICIENT:  # constant columns: deficient until one changes
                return _deficient(self._p, tuple(rows))
            return self._refactor()  # whitening failed: retry on the new window
        self._state, fit = self._step(self._state, row, old, self._ctx, tuple(rows))
        if fit.ss_res < _CANCEL * fit.ss_tot:
            _direct_ss(fit, self._n - self._p)
        return fit

    def prefill(self, rows: Sequence[tuple[float, ...]]) -> None:
        """``update_row`` on each row in turn, fits discarded; rows that do not complete the
        window are only checked and stored (the offline replay of a buffered window)."""
        buf = self._rows
        last = self._n - 1
        for row in rows:
            if len(buf) >= last:
                self.update_row(row)
            elif not _hypot(*row) <= _BIG:
                self._reject("non-finite or out-of-range value (|x| > 1e100)")
            else:
                buf.append(row)

    def _reject(self, reason: str) -> None:
        self._rejected += 1
        self._last_reason = reason
        return None

    # -- numerics ----------------------------------------------------------------------

    def _refactor(self, detect: bool = False) -> WindowFit:
        """Recompute everything from the ring buffer (O(n p²)), then solve.

        Constant columns are re-detected unless an intercept column is established (it is
        checked on every row; another column becoming constant makes ``whiten`` fail, and the
        refactorisation is then retried with detection).
        """
        self._since = 0
        p, n = self._p, self._n
        rows = tuple(self._rows)
        a = np.fromiter(chain.from_iterable(rows), float, n * (p + 1)).reshape(n, p + 1)
        mode = self._mode
        detect = detect or not isinstance(mode, int) or self._step is None
        if detect:
            first = rows[0]
            consts = [j for j in range(p) if all(r[j] == first[j] for r in rows)]
            if not consts:
                mode = None
            elif len(consts) == 1 and first[consts[0]] != 0.0:
                mode = consts[0]
            else:
                mode = _DEFICIENT
            self._mode = mode
            self._const = tuple(consts)
        mean = _add_reduce(a, 0) / n  # = a.sum(axis=0), without its Python wrapper
        ref = mean.tolist()
        for j in self._const:  # exact, for the constant-column check
            ref[j] = rows[0][j]
        self._ref = ref_t = tuple(ref)
        self._step = None
        if mode == _DEFICIENT:
            return _deficient(p, rows)
        d = a - mean
        cen = (d.T @ d).ravel().tolist()  # centred Gram matrix, all p + 1 columns
        whiten, solve, step = _kernels(p, mode)
        nf = float(n)
        t_flat = whiten(cen, ref_t, nf)
        if t_flat is None:  # a fitted column (numerically) constant, or rank-deficient
            return _deficient(p, rows) if detect else self._refactor(detect=True)
        # Whiten the rows, then form their Gram matrix (≈ I): slightly more accurate than
        # transforming the raw Gram matrix, which carries the cond² rounding.
        cols, place, upper = _layout(p, mode)
        q1 = len(cols) + 1
        t_full = [0.0] * ((p + 1) * q1)  # row-major (p + 1) × (q + 1)
        for (i, j), v in zip(place, (*t_flat, 1.0), strict=True):
            t_full[i * q1 + j] = v
        z = d @ np.array(t_full).reshape(p + 1, q1)
        g = (z.T @ z).ravel().tolist()
        state = [g[k] for k in upper] + [ref_t[j] for j in cols] + [ref_t[p]] + t_flat
        tail = (nf, 1.0 / nf, 0.5 * (1.0 - 1.0 / nf), float(n - p), n)
        if mode is not None:
            tail += (ref_t[mode],)
        self._ctx = tail
        self._step = step
        self._state, fit = solve(state, tail, rows)
        if fit.ss_res < _CANCEL * fit.ss_tot:
            _direct_ss(fit, n - p)
        return fit


# -- helpers -------------------------------------------------------------------------------


def _is_int(x: object) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool)


@cache
def _layout(p: int, mode: int | None) -> tuple[list[int], list[tuple[int, int]], list[int]]:
    """The fitted columns; where T's entries (then τ's 1) go in the (p+1)×(q+1) matrix that
    takes centred raw rows (φ, τ) to z; the flat indices of the upper triangle of zᵀz."""
    cols = _cols(p, mode)
    q = len(cols)
    place = [(cols[i], j) for i in range(q) for j in range(i, q)] + [(p, q)]
    upper = [a * (q + 1) + b for a in range(q + 1) for b in range(a, q + 1)]
    return cols, place, upper


def _cols(p: int, mode: int | None) -> list[int]:
    """The fitted (non-constant) columns of a kernel mode."""
    return [j for j in range(p) if j != mode]


def _direct_ss(fit: WindowFit, dof: int) -> None:
    """Replace the Schur-complement SS_res (relative error ~1e-15/(1 − R²)) by the direct
    sum of squared residuals of the window's rows at θ̂ (O(n p); SS_res is stationary in θ,
    so θ̂'s own rounding enters only to second order), and R², σ with it. Used when
    1 − R² < ``_CANCEL``."""
    rows = fit._rows
    th = fit.theta
    if not rows:
        return
    ss = 0.0
    for r in rows:
        e = r[-1] - math.fsum([a * b for a, b in zip(r, th, strict=False)])
        ss += e * e
    _set_ss_res(fit, ss)
    _set_r2(fit, 1.0 - ss / fit.ss_tot)
    _set_sigma(fit, math.sqrt(ss / dof) if dof > 0 else 0.0)


def _deficient(p: int, rows: tuple[tuple[float, ...], ...], ss_tot: float = _NAN) -> WindowFit:
    """The fit of a rank-deficient window: NaN θ, R², σ, SS_res; cond = inf."""
    if ss_tot != ss_tot:
        taus = [r[-1] for r in rows]
        mu = math.fsum(taus) / len(taus)
        ss_tot = math.fsum((t - mu) * (t - mu) for t in taus)
    return WindowFit((_NAN,) * p, _NAN, _NAN, _NAN, ss_tot, len(rows), rows, math.inf)


def _scaled_cond(rows: tuple[tuple[float, ...], ...], p: int) -> float:
    """2-norm condition number of Φ with unit-norm columns (numpy SVD)."""
    a = np.array(rows, dtype=float)[:, :p]
    norms = np.sqrt(np.einsum("ij,ij->j", a, a))
    if not np.all(norms > 0.0):
        return math.inf
    sv = np.linalg.svd(a / norms, compute_uv=False)
    if not sv[-1] > _SV_TOL * sv[0]:
        return math.inf
    return float(sv[0] / sv[-1])


# -- generated kernels ---------------------------------------------------------------------
#
# A refactorisation hands ``whiten`` the window-centred Gram matrix of the raw rows over all
# p + 1 columns (row-major, names C{a}_{b}; τ is column p) and the reference row R (window
# means; the exact value for a constant column). The kernels of mode k (intercept column k,
# or None) work in whitened coordinates z = ((φ_J − r) T, τ − τ̄): the q fitted columns J at
# indices 0..q−1, τ at index q. Their state is the upper triangle of the centred Gram matrix
# of z (c{a}_{b}), the raw window means r of the fitted columns and τ̄ (r{i}, te), and T
# (upper triangle, row-major, t{i}_{j}). When a row z replaces a row o (n fixed, δ = z − o,
# z centred before the step): C' = C + w δᵀ + δ wᵀ with w = o + ½(1 − 1/n) δ, and the means
# move by (φ_new − φ_old)/n in raw coordinates, so z stays centred (no offset cancellation).


def _unpack(names: Sequence[str], src: str) -> str:
    return f"    {', '.join(names)}, = {src}\n" if names else ""


def _body(lines: Sequence[str]) -> str:
    return "".join(f"    {line}\n" for line in lines)


def _tri(prefix: str, q: int) -> list[str]:
    return [f"{prefix}{i}_{j}" for i in range(q) for j in range(i, q)]


def _sym(prefix: str, a: int, b: int) -> str:
    return f"{prefix}{min(a, b)}_{max(a, b)}"


def _vec(prefix: str, m: int) -> list[str]:
    return [f"{prefix}{a}" for a in range(m)]


def _state_names(q: int) -> list[str]:
    return _tri("c", q + 1) + _vec("r", q) + ["te"] + _tri("t", q)


def _ctx_names(q: int, mode: int | None) -> list[str]:
    return ["nf", "inv", "h", "dof", "ni"] + ([] if mode is None else ["rk"])


def _full(prefix: str, m: int) -> list[str]:
    """Names of a symmetric m×m matrix passed row-major (both triangles, same names)."""
    return [_sym(prefix, a, b) for a in range(m) for b in range(m)]


def _whiten_src(p: int, mode: int | None) -> str:
    """whiten(C, R, nf) → T (upper, row-major) with Tᵀ B T = I, or None if B is singular.

    B is the Gram matrix of the fitted columns: centred with an intercept, raw without. A
    column whose centred Σ d² is below 1e-24 of its n·mean² is (numerically) constant: None.
    """
    cols = _cols(p, mode)
    q = len(cols)
    lines = []
    for a in cols:
        if mode is not None:  # with an intercept, a fitted column must vary
            test = f"C{a}_{a} > _CTOL * nf * R{a} * R{a}"
        else:  # without one, it must not be all zero
            test = f"C{a}_{a} + nf * R{a} * R{a} > 0.0"
        lines.append(f"if not {test}:\n        return None")
    for i, a in enumerate(cols):
        for j, b in enumerate(cols[: i + 1]):
            extra = "" if mode is not None else f" + nf * R{a} * R{b}"
            lines.append(f"b{i}_{j} = {_sym('C', a, b)}{extra}")
    lines += [f"k{i} = 1.0 / _sqrt(b{i}_{i})" for i in range(q)]
    for i in range(q):  # Cholesky L Lᵀ of the scaled matrix k_i b_ij k_j
        for j in range(i + 1):
            terms = [f"b{i}_{j} * k{i} * k{j}"] + [f"l{i}_{m} * l{j}_{m}" for m in range(j)]
            acc = " - ".join(terms)
            if i == j:
                lines += [f"v = {acc}", "if not v > _WTOL:\n        return None"]
                lines.append(f"l{i}_{i} = _sqrt(v)")
            else:
                lines.append(f"l{i}_{j} = ({acc}) / l{j}_{j}")
    for j in range(q):  # W = (Lᵀ)⁻¹, upper; T = diag(k) W
        lines.append(f"w{j}_{j} = 1.0 / l{j}_{j}")
        for i in range(j - 1, -1, -1):
            acc = " + ".join(f"l{m}_{i} * w{m}_{j}" for m in range(i + 1, j + 1))
            lines.append(f"w{i}_{j} = -({acc}) / l{i}_{i}")
    tri = ", ".join(f"w{i}_{j} * k{i}" for i in range(q) for j in range(i, q))
    lines.append(f"return [{tri}]")
    head = _unpack(_full("C", p + 1), "C") + _unpack(_vec("R", p + 1), "R")
    return "def whiten(C, R, nf):\n" + head + _body(lines)


def _cholesky(mat: list[list[str]], fac: str, q: int) -> list[str]:
    """Straight-line Cholesky ``mat`` = L Lᵀ (names {fac}{i}_{j}); a pivot ≤ tol → _FAIL."""
    lines = []
    for i in range(q):
        for j in range(i):
            acc = " - ".join([mat[i][j]] + [f"{fac}{i}_{m} * {fac}{j}_{m}" for m in range(j)])
            lines.append(f"{fac}{i}_{j} = ({acc}) / {fac}{j}_{j}")
        acc = " - ".join([mat[i][i]] + [f"{fac}{i}_{m} * {fac}{i}_{m}" for m in range(i)])
        lines += [f"v = {acc}", "if not v > tol:\n        return _FAIL", f"{fac}{i}_{i} = _sqrt(v)"]
    return lines


def _forward(fac: str, rhs: list[str], out: str, q: int) -> list[str]:
    """{out}_i from L {out} = rhs (L lower, names {fac}{i}_{j})."""
    lines = []
    for i in range(q):
        acc = " - ".join([f"({rhs[i]})"] + [f"{fac}{i}_{m} * {out}{m}" for m in range(i)])
        lines.append(f"{out}{i} = ({acc}) / {fac}{i}_{i}")
    return lines


def _solve_lines(p: int, mode: int | None) -> list[str]:
    """Lines from the state (c, r, te, t) to the next state ``S2`` and the fit ``f``.

    With an intercept: C_JJ (fitted block of the whitened centred Gram matrix, ≈ I) = L Lᵀ;
    y = L⁻¹ c_Jτ; SS_res = c_ττ − ‖y‖² (Schur complement); Lᵀ x = y; θ_J = T x and
    θ_k = (τ̄ − r̄ T x) / φ_k. When a pivot leaves [1/2, 2], re-whitening T ← T L⁻ᵀ makes
    C_JJ = I again with c_Jτ ← y (then x = y). Without one: (C + n r̄' r̄'ᵀ) x = c_Jτ + n τ̄ r̄'
    (r̄' = r̄ T) by Cholesky, T kept until the next refactorisation.
    """
    cols = _cols(p, mode)
    q = len(cols)
    names = _state_names(q)
    lines = [f"rp{j} = " + " + ".join(f"r{m} * t{m}_{j}" for m in range(j + 1)) for j in range(q)]
    if mode is not None:
        if q:
            lines.append("tol = _TOL * (" + " + ".join(f"c{i}_{i}" for i in range(q)) + f") / {q}")
        lines += _cholesky([[_sym("c", i, j) for j in range(q)] for i in range(q)], "l", q)
        lines += _forward("l", [f"c{i}_{q}" for i in range(q)], "y", q)
        # Re-whiten only when C_JJ has drifted from I (a pivot outside [1/4, 4]): every
        # re-whitening rounds T, so doing it at every step would accumulate that rounding.
        drift = " or ".join(f"not 0.5 < l{i}_{i} < 2.0" for i in range(q)) or "False"
        lines.append(f"if {drift}:")
        sub = []
        for i in range(q):  # G = L⁻¹ (lower)
            sub.append(f"k{i}_{i} = 1.0 / l{i}_{i}")
            for j in range(i - 1, -1, -1):
                acc = " + ".join(f"l{i}_{m} * k{m}_{j}" for m in range(j, i))
                sub.append(f"k{i}_{j} = -({acc}) * k{i}_{i}")
        for i in range(q):  # T ← T Gᵀ (upper; row i right to left reads only its left part)
            for j in range(q - 1, i - 1, -1):
                acc = " + ".join(f"t{i}_{m} * k{j}_{m}" for m in range(i, j + 1))
                sub.append(f"t{i}_{j} = {acc}")
        sub += [
            f"rp{j} = " + " + ".join(f"rp{m} * k{j}_{m}" for m in range(j + 1))
            for j in range(q - 1, -1, -1)
        ]
        fresh = {f"c{i}_{j}": ("1.0" if i == j else "0.0") for i in range(q) for j in range(i, q)}
        fresh.update({f"c{i}_{q}": f"y{i}" for i in range(q)})
        sub.append("S2 = [" + ", ".join(fresh.get(nm, nm) for nm in names) + "]")
        sub += [f"x{i} = y{i}" for i in range(q)]
        lines += [f"    {x}" for x in sub] + ["else:"]
        sub = ["S2 = [" + ", ".join(names) + "]"]
        for i in range(q - 1, -1, -1):  # Lᵀ x = y
            acc = " - ".join([f"y{i}"] + [f"l{m}_{i} * x{m}" for m in range(i + 1, q)])
            sub.append(f"x{i} = ({acc}) / l{i}_{i}")
        lines += [f"    {x}" for x in sub]
        lines.append("ss_res = " + " - ".join([f"c{q}_{q}"] + [f"y{i} * y{i}" for i in range(q)]))
        acc = " - ".join(["te"] + [f"rp{i} * x{i}" for i in range(q)])
        lines.append(f"th{mode} = ({acc}) / rk")
    else:
        lines.append("S2 = [" + ", ".join(names) + "]")
        mat = [[f"{_sym('c', i, j)} + nf * rp{i} * rp{j}" for j in range(q)] for i in range(q)]
        lines.append("tol = _TOL * (" + " + ".join(f"({mat[i][i]})" for i in range(q)) + f") / {q}")
        lines += _cholesky([[f"({e})" for e in row] for row in mat], "a", q)
        lines += _forward("a", [f"c{i}_{q} + nf * te * rp{i}" for i in range(q)], "e", q)
        for i in range(q - 1, -1, -1):
            acc = " - ".join([f"e{i}"] + [f"a{m}_{i} * x{m}" for m in range(i + 1, q)])
            lines.append(f"x{i} = ({acc}) / a{i}_{i}")
        # SS_res = ‖ẽ − Z̃x‖² + n (τ̄ − r̄'ᵀx)², both from centred sums.
        quad = [f"c{q}_{q}"]
        for i in range(q):
            inner = "".join(f" + 2.0 * {_sym('c', i, j)} * x{j}" for j in range(i))
            quad.append(f"x{i} * (c{i}_{i} * x{i} - 2.0 * c{i}_{q}{inner})")
        lines.append("quad = " + " + ".join(quad))
        lines.append("off = te - " + " - ".join(f"rp{i} * x{i}" for i in range(q)))
        lines.append("if quad < 0.0:\n        quad = 0.0")
        lines.append("ss_res = quad + nf * off * off")
    for i, j in enumerate(cols):  # θ = T x (T upper triangular)
        lines.append(f"th{j} = " + " + ".join(f"t{i}_{m} * x{m}" for m in range(i, q)))
    lines += [
        "if ss_res < 0.0:\n        ss_res = 0.0",
        f"ss_tot = c{q}_{q}",
        # The frozen dataclass's __init__ costs ~1 µs: fill the slots directly (same object).
        "f = _new(_Fit)",
        "_set_theta(f, (" + ", ".join(f"th{j}" for j in range(p)) + ",))",
        "_set_r2(f, 1.0 - ss_res / ss_tot if ss_tot > 0.0 else _NAN)",
        "_set_sigma(f, _sqrt(ss_res / dof) if dof > 0.0 else 0.0)",
        "_set_ss_res(f, ss_res)",
        "_set_ss_tot(f, ss_tot)",
        "_set_n(f, ni)",
        "_set__rows(f, rows)",
        "_set__cond(f, _NAN)",
    ]
    return lines


@cache
def _kernels(p: int, mode: int | None) -> tuple[Callable[..., object], ...]:
    """(whiten, solve, step) for p regressors with intercept column ``mode``.

    solve(S, ctx, rows) → (new state, WindowFit) from the state S. step(S, row, old, ctx,
    rows) → (new state, WindowFit): add ``row``, drop ``old`` (raw rows (φ..., τ)), solve.
    A rank-deficient window returns the un-re-whitened state and a NaN fit.
    """
    cols = _cols(p, mode)
    q = len(cols)
    names = _state_names(q)
    ctx = _unpack(_ctx_names(q, mode), "C")
    fail = f"[{', '.join(names)}], _deficient_fit({p}, rows, c{q}_{q})"
    solve = _body(_solve_lines(p, mode)).replace("return _FAIL", f"return {fail}")
    solve_src = "def solve(S, C, rows):\n" + ctx + _unpack(names, "S") + solve
    solve_src += "    return S2, f\n"

    slide = []
    for i, j in enumerate(cols):
        slide += [f"u{i} = x{j} - r{i}", f"v{i} = y{j} - r{i}"]
    for j in range(q):
        slide.append(f"z{j} = " + " + ".join(f"u{i} * t{i}_{j}" for i in range(j + 1)))
        slide.append(f"o{j} = " + " + ".join(f"v{i} * t{i}_{j}" for i in range(j + 1)))
    slide += [f"z{q} = x{p} - te", f"o{q} = y{p} - te"]
    for a in range(q + 1):
        slide += [f"d{a} = z{a} - o{a}", f"w{a} = o{a} + h * d{a}"]
    for a in range(q + 1):
        for b in range(a, q + 1):
            slide.append(f"c{a}_{b} = c{a}_{b} + w{a} * d{b} + d{a} * w{b}")
    # Re-centre: the reference follows the window mean, so z stays centred.
    slide += [f"r{i} = r{i} + (u{i} - v{i}) * inv" for i in range(q)]
    slide.append(f"te = te + (x{p} - y{p}) * inv")
    step_src = "def step(S, row, old, C, rows):\n" + ctx + _unpack(names, "S")
    step_src += _unpack(_vec("x", p + 1), "row") + _unpack(_vec("y", p + 1), "old")
    step_src += _body(slide) + solve + "    return S2, f\n"
    return (
        _compile(_whiten_src(p, mode), "whiten"),
        _compile(solve_src, "solve"),
        _compile(step_src, "step"),
    )


_set_ss_res = WindowFit.ss_res.__set__  # type: ignore[attr-defined]
_set_r2 = WindowFit.r2.__set__  # type: ignore[attr-defined]
_set_sigma = WindowFit.sigma.__set__  # type: ignore[attr-defined]


def _compile(src: str, name: str) -> Callable[..., object]:
    scope: dict[str, object] = {
        "_sqrt": math.sqrt,
        "_TOL": _PIVOT_TOL,
        "_WTOL": _WHITEN_TOL,
        "_CTOL": _CONST_TOL,
        "_NAN": _NAN,
        "_Fit": WindowFit,
        "_new": object.__new__,
        "_deficient_fit": _deficient,
    }
    for slot in WindowFit.__slots__:
        scope[f"_set_{slot}"] = getattr(WindowFit, slot).__set__
    exec(compile(src, f"<window_ls {name}>", "exec"), scope)  # noqa: S102 - generated code
    return scope[name]  # type: ignore[return-value]

"""Moving-window least squares τ = Φ θ (paper §III-A steps 2–3, eq. 5–7), O(p²) add/drop.

The segmenter fits every hypothesis over the last n samples at every 50 Hz step. Re-solving
each window (``numpy.linalg.lstsq``, the paper's computation) costs O(n p²) plus numpy's
per-call overhead; here the newest row is added to, and the oldest dropped from, running sums
of a *centred, whitened* copy of the rows in O(p²), then a p×p Cholesky factor (p³/6 flops,
tiny for p ≤ 6) gives θ̂, R² and σ.

Numerics (docs/model.md, "Segmentation tests"):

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
- Speed: the whiten/add/drop/solve arithmetic is plain Python floats (numpy's per-call
  overhead would dominate at p ≤ 6): written out for the contact models' shapes (p = 4 with
  the intercept in column 1, p = 2 without, p = 1 with it in column 0;
  core/ident/ls_kernels.py), as loops for any other p (core/ident/ls_loops.py), the same
  bits either way; each refactorisation picks one (``kernel_for``). It uses numpy for the
  O(n p²) sums.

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
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import chain

import numpy as np

from propid.core.errors import ConfigError
from propid.core.ident.ls_kernels import KERNELS
from propid.core.ident.ls_loops import CENTRED, EMPTY, RAW, Kernel, Layout, Matrix, Whitened

#: Largest accepted |value| in a row: squares and cross products stay far from overflow.
_BIG = 1e100
#: Below this 1 − R² the Schur-complement SS_res loses more than ~1e-10 relative: it is then
#: summed directly from the window's rows (``_direct_ss``).
_CANCEL = 1e-5
#: Singular-value ratio below which ``cond`` reports inf rather than a rounding artefact.
_SV_TOL = 1e-15

Rows = tuple[tuple[float, ...], ...]


@dataclass(slots=True)
class WindowFit:
    """Least-squares fit over one full window (paper eq. 6–7, docs/model.md).

    ``theta`` in the regressors' order; ``r2`` = 1 − SS_res/SS_tot with SS_tot centred on the
    window mean of τ (NaN when SS_tot == 0); ``sigma`` = sqrt(SS_res / (n − p)) (0.0 when
    p == n), in τ's unit; ``rows`` the window's rows (φ..., τ) in ring order. ``cond``
    (computed on first access with one small SVD, then kept) is the 2-norm condition
    number of the column-scaled window Φ, the excitation measure — inf when rank-deficient.
    A fit is a record of one window: nothing changes it after it is made (it is not frozen
    only because a frozen dataclass costs a microsecond more to build, per window step).
    """

    theta: tuple[float, ...]
    r2: float
    sigma: float
    ss_res: float
    ss_tot: float
    n: int
    rows: Rows = field(default=(), repr=False, compare=False)
    _cond: float | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def cond(self) -> float:
        """Condition number of the column-scaled window Φ (inf for a deficient window)."""
        if self._cond is None:
            if not self.rows or any(math.isnan(v) for v in self.theta):
                self._cond = math.inf
            else:
                self._cond = _scaled_cond(self.rows, len(self.theta))
        return self._cond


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
        self._state = EMPTY
        self._layout: Layout | None = None  # None: no valid state (deficient, or not yet)
        self._deficient = False  # two constant columns, a zero constant, ...: until one changes
        self._const: tuple[int, ...] = ()  # columns that must stay equal to _ref
        self._ref: tuple[float, ...] = ()
        self._intercept: int | None = None  # the constant non-zero column, if one
        self._since = 0

    @property
    def full(self) -> bool:
        """True once the window holds ``window`` rows."""
        return len(self._rows) == self._n

    @property
    def n_params(self) -> int:
        return self._p

    def taus(self) -> list[float]:
        """The window's τ values, oldest first."""
        rows, h = self._rows, self._head
        return [r[-1] for r in rows[h:] + rows[:h]]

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
            self._reject("non-numeric row or tau")
            return None
        if len(row) != self._p + 1:
            self._reject(f"row has {len(row) - 1} regressors, expected {self._p}")
            return None
        return self.update_row(row)

    def update_row(self, row: tuple[float, ...]) -> WindowFit | None:
        """``update`` for a caller that already holds the row as a tuple (φ..., τ) of
        ``n_params + 1`` floats (the segmenter); non-finite or huge values are still refused."""
        if not math.hypot(*row) <= _BIG:  # _in_range, inline
            self._reject("non-finite or out-of-range value (|x| > 1e100)")
            return None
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
        for j in self._const:
            if row[j] != self._ref[j]:
                return self._refactor()
        if self._since >= self._every:
            return self._refactor()
        lay = self._layout
        if lay is None:
            if self._deficient:  # constant columns: deficient until one changes
                return _deficient(self._p, tuple(rows))
            return self._refactor()  # whitening failed: retry on the new window
        state = self._state
        lay.kernel.slide(state, row, old, lay)
        return _fit(state, lay, tuple(rows))

    def prefill(self, rows: Sequence[tuple[float, ...]]) -> None:
        """``update_row`` on each row in turn, fits discarded; rows that do not complete the
        window are only checked and stored (the offline replay of a buffered window)."""
        buf = self._rows
        last = self._n - 1
        for row in rows:
            if len(buf) >= last:
                self.update_row(row)
            elif not _in_range(row):
                self._reject("non-finite or out-of-range value (|x| > 1e100)")
            else:
                buf.append(row)

    def _reject(self, reason: str) -> None:
        self._rejected += 1
        self._last_reason = reason

    # -- numerics ----------------------------------------------------------------------

    def _detect_constant_columns(self, rows: Rows) -> None:
        """Set the intercept column (one constant non-zero column) or the deficient flag."""
        first = rows[0]
        consts = [j for j in range(self._p) if all(r[j] == first[j] for r in rows)]
        self._const = tuple(consts)
        self._deficient = len(consts) > 1 or (len(consts) == 1 and first[consts[0]] == 0.0)
        self._intercept = consts[0] if len(consts) == 1 and not self._deficient else None

    def _refactor(self, detect: bool = False) -> WindowFit:
        """Recompute everything from the ring buffer (O(n p²)), then solve.

        Constant columns are re-detected unless an intercept column is established (it is
        checked on every row; another column becoming constant makes whitening fail, and the
        refactorisation is then retried with detection).
        """
        self._since = 0
        p, n = self._p, self._n
        rows = tuple(self._rows)
        prev = self._layout
        if detect or prev is None or prev.intercept is None:
            detect = True
            self._detect_constant_columns(rows)
        else:
            self._intercept = prev.intercept
        self._layout = None
        a = np.fromiter(chain.from_iterable(rows), float, n * (p + 1)).reshape(n, p + 1)
        mean = np.add.reduce(a, axis=0) / n  # = a.sum(axis=0), without its wrapper
        ref = mean.tolist()
        for j in self._const:  # exact, for the constant-column check
            ref[j] = rows[0][j]
        self._ref = tuple(ref)
        if self._deficient:
            return _deficient(p, rows)
        lay = self._layout_for(prev, ref)
        d = a - mean
        t = lay.kernel.whiten((d.T @ d).tolist(), ref, lay.nf, lay.cols)
        if t is None:  # a fitted column (numerically) constant, or rank-deficient
            return _deficient(p, rows) if detect else self._refactor(detect=True)
        self._state = state = _whitened(d, t, lay.cols, ref)
        self._layout = lay
        return _fit(state, lay, rows)

    def _layout_for(self, prev: Layout | None, ref: Sequence[float]) -> Layout:
        """The layout for the current intercept column: ``prev`` when unchanged."""
        k = self._intercept
        value = math.nan if k is None else ref[k]
        if (
            prev is not None
            and prev.intercept == k
            and (k is None or prev.intercept_value == value)
        ):
            return prev
        p, nf = self._p, float(self._n)
        cols = tuple(j for j in range(p) if j != k)
        return Layout(
            p, cols, k, value, nf, 1.0 / nf, 0.5 * (1.0 - 1.0 / nf), nf - p, kernel_for(p, k)
        )


# -- helpers -------------------------------------------------------------------------------


def _is_int(x: object) -> bool:
    return isinstance(x, int | np.integer) and not isinstance(x, bool)


def _in_range(row: tuple[float, ...]) -> bool:
    """Every value finite with |x| ≤ 1e100 (the Euclidean norm is NaN or inf otherwise)."""
    return math.hypot(*row) <= _BIG


def _fit(state: Whitened, lay: Layout, rows: Rows) -> WindowFit:
    """The fit of the current state (the kernel re-whitens it when it has drifted)."""
    ss_tot = state.gram[-1][-1]  # c_ττ = Σ (τ − τ̄)²
    solved = lay.kernel.solve(state, lay)
    if solved is None:
        return _deficient(lay.p, rows, ss_tot)
    theta, ss_res = solved
    if ss_res < 0.0:  # rounding
        ss_res = 0.0
    if ss_res < _CANCEL * ss_tot:
        ss_res = _direct_ss(rows, theta)
        r2 = 1.0 - ss_res / ss_tot
    else:
        r2 = 1.0 - ss_res / ss_tot if ss_tot > 0.0 else math.nan
    dof = lay.dof
    sigma = math.sqrt(ss_res / dof) if dof > 0.0 else 0.0
    return WindowFit(theta, r2, sigma, ss_res, ss_tot, len(rows), rows)


def _whitened(d: np.ndarray, t: Matrix, cols: tuple[int, ...], ref: Sequence[float]) -> Whitened:
    """The state from the window's centred raw rows ``d`` (n × (p+1)) and T.

    The rows are whitened first and their Gram matrix (≈ I) formed from them: slightly more
    accurate than transforming the raw Gram matrix, which carries the cond² rounding. The
    matrix takes centred raw rows (φ, τ) to z: T in the fitted columns' rows, 1 for τ.
    """
    p1, q = d.shape[1], len(cols)
    to_z = np.zeros((p1, q + 1))
    for i, c in enumerate(cols):
        to_z[c, i:q] = t[i][i:]
    to_z[p1 - 1, q] = 1.0
    z = d @ to_z
    gram = (z.T @ z).tolist()
    for i in range(1, q + 1):  # symmetric: the lower triangle mirrors the upper
        gi = gram[i]
        for j in range(i):
            gi[j] = gram[j][i]
    return Whitened(gram, [ref[j] for j in cols] + [ref[p1 - 1]], t)


def _direct_ss(rows: Rows, theta: tuple[float, ...]) -> float:
    """SS_res summed directly from the window's rows at θ̂ (O(n p); SS_res is stationary in
    θ, so θ̂'s own rounding enters only to second order), for 1 − R² < ``_CANCEL``, where
    the Schur complement's relative error ~1e-15/(1 − R²) is too large."""
    ss = 0.0
    for r in rows:
        e = r[-1] - math.fsum([a * b for a, b in zip(r, theta, strict=False)])
        ss += e * e
    return ss


def _deficient(p: int, rows: Rows, ss_tot: float = math.nan) -> WindowFit:
    """The fit of a rank-deficient window: NaN θ, R², σ, SS_res; cond = inf."""
    if math.isnan(ss_tot):
        taus = [r[-1] for r in rows]
        mu = math.fsum(taus) / len(taus)
        ss_tot = math.fsum((t - mu) * (t - mu) for t in taus)
    nan = math.nan
    return WindowFit((nan,) * p, nan, nan, nan, ss_tot, len(rows), rows)


def _scaled_cond(rows: Rows, p: int) -> float:
    """2-norm condition number of Φ with unit-norm columns (numpy SVD)."""
    a = np.array(rows, dtype=float)[:, :p]
    norms = np.sqrt(np.einsum("ij,ij->j", a, a))
    if not np.all(norms > 0.0):
        return math.inf
    sv = np.linalg.svd(a / norms, compute_uv=False)
    if not sv[-1] > _SV_TOL * sv[0]:
        return math.inf
    return float(sv[0] / sv[-1])


def kernel_for(p: int, intercept: int | None) -> Kernel:
    """The slide and solve for p regressors with this intercept column (None: none): the
    straight-line kernel of a contact model's shape (core/ident/ls_kernels.py), else the
    loops (core/ident/ls_loops.py), which give the same bits."""
    kernel = KERNELS.get((p, intercept))
    if kernel is not None:
        return kernel
    return RAW if intercept is None else CENTRED

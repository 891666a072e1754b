"""Window least-squares numerics for any number of regressors, as loops (docs/model.md,
"Segmentation tests"; core/ident/window_ls.py describes the method).

The state between refactorisations (:class:`Whitened`), what a refactorisation fixes
(:class:`Layout`), the whitening transform T, the sliding Welford update of the whitened,
centred Gram matrix and the two solves (with and without an intercept column). These loops
serve every p; core/ident/ls_kernels.py writes the same arithmetic out for the contact
models' shapes, and the loops are its oracle (tests/core/test_ls_kernels.py).

Sums are accumulated left to right from their first term (``acc = x0; acc += x1; …``),
never with ``sum()``, so each result is one fixed sequence of roundings.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

#: A pivot of the whitened system below this fraction of its mean diagonal: rank-deficient.
PIVOT_TOL = 1e-10
#: Smallest Cholesky pivot of the column-scaled Gram matrix that whitening accepts
#: (condition number of the fitted columns up to ~1e7); below it the window is deficient.
WHITEN_TOL = 1e-14
#: A fitted column with centred Σ d² below this fraction of n·mean² is numerically constant.
CONST_TOL = 1e-24

Matrix = list[list[float]]
Row = tuple[float, ...]
#: (θ̂ in the regressors' order, SS_res), or None for a rank-deficient window.
Solved = tuple[tuple[float, ...], float] | None


class Whitened(NamedTuple):
    """The sliding state between refactorisations (q fitted columns J), updated in place.

    ``gram``: centred Gram matrix of z = ((φ_J − r̄) T, τ − τ̄), (q+1)×(q+1), symmetric,
    its fitted block ≈ I; ``mean``: the window means (r̄ of the raw fitted columns, then τ̄);
    ``t``: T, q×q upper triangular.
    """

    gram: Matrix
    mean: list[float]
    t: Matrix


EMPTY = Whitened([], [], [])


class Kernel(NamedTuple):
    """The arithmetic for one (p, intercept column) shape.

    ``whiten(cen, ref, n, cols)``: T from the window-centred Gram matrix of the raw rows and
    their means (:func:`whitener`), or None; ``slide(state, new, old, layout)`` replaces the
    window's row ``old`` by ``new`` in the state, in place; ``solve(state, layout)`` gives
    (θ̂, SS_res), or None when deficient (it may re-whiten the state).
    """

    whiten: Callable[[Matrix, Sequence[float], float, tuple[int, ...]], Matrix | None]
    slide: Callable[[Whitened, Row, Row, Layout], None]
    solve: Callable[[Whitened, Layout], Solved]


@dataclass(frozen=True)
class Layout:
    """What a refactorisation fixes until the next one: the fitted columns, the intercept
    column (None: none) and its value, and the window's constants."""

    p: int
    cols: tuple[int, ...]
    intercept: int | None
    intercept_value: float
    nf: float  # n
    inv: float  # 1/n
    half: float  # ½ (1 − 1/n), the sliding Welford weight
    dof: float  # n − p
    kernel: Kernel  # the slide and solve for this (p, intercept)


# -- the loops -----------------------------------------------------------------------------


def _times_upper(u: Sequence[float], t: Matrix) -> list[float]:
    """The row vector u T for q×q upper-triangular T: (u T)_j = Σ_{i ≤ j} u_i T_ij."""
    out = []
    for j in range(len(t)):
        acc = u[0] * t[0][j]
        for i in range(1, j + 1):
            acc += u[i] * t[i][j]
        out.append(acc)
    return out


def cholesky(a: Sequence[Sequence[float]], q: int, tol: float) -> Matrix | None:
    """L (lower) with A = L Lᵀ for the leading q×q block of A, read from its lower triangle
    a[i][j], j ≤ i; None when a pivot L_ii² is not above ``tol``."""
    low: Matrix = []
    for i in range(q):
        li = [0.0] * q
        for j in range(i):  # L_ij = (A_ij − Σ_{m<j} L_im L_jm) / L_jj
            lj = low[j]
            acc = a[i][j]
            for m in range(j):
                acc -= li[m] * lj[m]
            li[j] = acc / lj[j]
        acc = a[i][i]  # L_ii² = A_ii − Σ_{m<i} L_im²
        for m in range(i):
            acc -= li[m] * li[m]
        if not acc > tol:
            return None
        li[i] = math.sqrt(acc)
        low.append(li)
    return low


def _forward(low: Matrix, rhs: Sequence[float]) -> list[float]:
    """y with L y = rhs (L lower): y_i = (rhs_i − Σ_{m<i} L_im y_m) / L_ii."""
    y: list[float] = []
    for i, li in enumerate(low):
        acc = rhs[i]
        for m in range(i):
            acc -= li[m] * y[m]
        y.append(acc / li[i])
    return y


def _back(low: Matrix, y: Sequence[float]) -> list[float]:
    """x with Lᵀ x = y (L lower): x_i = (y_i − Σ_{m>i} L_mi x_m) / L_ii."""
    q = len(y)
    x = [0.0] * q
    for i in range(q - 1, -1, -1):
        acc = y[i]
        for m in range(i + 1, q):
            acc -= low[m][i] * x[m]
        x[i] = acc / low[i][i]
    return x


def _times_vector(t: Matrix, x: Sequence[float]) -> list[float]:
    """T x for upper-triangular T: (T x)_i = Σ_{m ≥ i} T_im x_m."""
    out = []
    for i, ti in enumerate(t):
        acc = ti[i] * x[i]
        for m in range(i + 1, len(x)):
            acc += ti[m] * x[m]
        out.append(acc)
    return out


def _pivot_tol(a: Sequence[Sequence[float]], q: int) -> float:
    """PIVOT_TOL times the mean of A's first q diagonal entries."""
    trace = a[0][0]
    for i in range(1, q):
        trace += a[i][i]
    return PIVOT_TOL * trace / q


def _drifted(low: Matrix) -> bool:
    """A pivot of L (C_JJ = L Lᵀ, ≈ I) outside [1/2, 2]."""
    return any(not 0.5 < li[i] < 2.0 for i, li in enumerate(low))


def _inverse_lower(low: Matrix) -> Matrix:
    """G = L⁻¹ (lower): G_ii = 1/L_ii, G_ij = −(Σ_{j ≤ m < i} L_im G_mj) G_ii for j < i."""
    q = len(low)
    g: Matrix = []
    for i in range(q):
        gi = [0.0] * q
        gi[i] = 1.0 / low[i][i]
        for j in range(i - 1, -1, -1):
            acc = low[i][j] * g[j][j]
            for m in range(j + 1, i):
                acc += low[i][m] * g[m][j]
            gi[j] = -acc * gi[i]
        g.append(gi)
    return g


def whitener(
    cen: Matrix, ref: Sequence[float], nf: float, cols: Sequence[int], centred: bool
) -> Matrix | None:
    """T (upper triangular) with Tᵀ B T = I, or None if B is singular.

    B is the Gram matrix of the fitted columns: the centred ``cen`` with an intercept, the
    raw cen + n r rᵀ without. With K = diag(B)^(−½), K B K = L Lᵀ and T = K L⁻ᵀ. A centred
    column with Σ d² ≤ 1e-24 n r² is (numerically) constant, a raw one must not be zero.
    """
    for a in cols:
        if centred and not cen[a][a] > CONST_TOL * nf * ref[a] * ref[a]:
            return None
        if not centred and not cen[a][a] + nf * ref[a] * ref[a] > 0.0:
            return None
    q = len(cols)
    b = [[cen[cols[i]][cols[j]] for j in range(i + 1)] for i in range(q)]  # lower triangle
    if not centred:
        b = [[bij + nf * ref[cols[i]] * ref[cols[j]] for j, bij in enumerate(bi)]
             for i, bi in enumerate(b)]  # fmt: skip
    k = [1.0 / math.sqrt(b[i][i]) for i in range(q)]
    scaled = [[bij * k[i] * k[j] for j, bij in enumerate(bi)] for i, bi in enumerate(b)]
    low = cholesky(scaled, q, WHITEN_TOL)
    if low is None:
        return None
    w: Matrix = [[0.0] * q for _ in range(q)]  # W = L⁻ᵀ (upper), column by column
    for j in range(q):
        w[j][j] = 1.0 / low[j][j]
        for i in range(j - 1, -1, -1):  # W_ij = −(Σ_{i < m ≤ j} L_mi W_mj) / L_ii
            acc = low[i + 1][i] * w[i + 1][j]
            for m in range(i + 2, j + 1):
                acc += low[m][i] * w[m][j]
            w[i][j] = -acc / low[i][i]
    return [[w[i][j] * k[i] if j >= i else 0.0 for j in range(q)] for i in range(q)]


def slide(s: Whitened, new: Row, old: Row, lay: Layout) -> None:
    """Replace the window's row ``old`` by ``new`` (raw rows (φ..., τ)) in place, n fixed.

    In z coordinates (centred on the current means), with δ = z_new − z_old and
    w = z_old + ½(1 − 1/n) δ: C' = C + w δᵀ + δ wᵀ (a sliding Welford update); the means
    then move by (φ_new − φ_old)/n, so z stays centred (no sum carries the mean).
    """
    gram, mean, t = s
    q = len(t)
    u = [new[c] - m for c, m in zip(lay.cols, mean, strict=False)]
    v = [old[c] - m for c, m in zip(lay.cols, mean, strict=False)]
    z = _times_upper(u, t)  # the new and the old row in z coordinates
    o = _times_upper(v, t)
    z.append(new[-1] - mean[q])
    o.append(old[-1] - mean[q])
    delta = [a - b for a, b in zip(z, o, strict=True)]
    w = [b + lay.half * d for b, d in zip(o, delta, strict=True)]
    for a in range(q + 1):  # C' = C + w δᵀ + δ wᵀ, upper triangle then mirrored
        ga, wa, da = gram[a], w[a], delta[a]
        for b in range(a, q + 1):
            ga[b] = gram[b][a] = ga[b] + wa * delta[b] + da * w[b]
    for i in range(q):
        mean[i] += (u[i] - v[i]) * lay.inv
    mean[q] += (new[-1] - old[-1]) * lay.inv


def solve_centred(s: Whitened, lay: Layout) -> Solved:
    """(θ̂, SS_res) with intercept column k, None if deficient (docs/model.md).

    C_JJ = L Lᵀ; y = L⁻¹ c_Jτ; SS_res = c_ττ − ‖y‖² (the Schur complement); Lᵀ x = y;
    θ_J = T x and θ_k = (τ̄ − r̄ T x) / φ_k. When a pivot of L leaves [1/2, 2] the state is
    re-whitened (``rewhiten``): then x = y. Re-whitening rounds T, so it is not done at
    every step.
    """
    g, mean, t = s
    q = len(t)
    rp = _times_upper(mean, t)  # r̄ T
    low = cholesky(g, q, _pivot_tol(g, q) if q else 0.0)
    if low is None:
        return None
    y = _forward(low, [g[i][q] for i in range(q)])
    ss_res = g[q][q]
    for yi in y:
        ss_res -= yi * yi
    if _drifted(low):
        rp = rewhiten(s, low, y, rp)
        x = y
    else:
        x = _back(low, y)
    acc = mean[q]
    for i in range(q):
        acc -= rp[i] * x[i]
    theta = [0.0] * lay.p
    assert lay.intercept is not None
    theta[lay.intercept] = acc / lay.intercept_value
    for c, v in zip(lay.cols, _times_vector(t, x), strict=True):
        theta[c] = v
    return tuple(theta), ss_res


def rewhiten(s: Whitened, low: Matrix, y: list[float], rp: list[float]) -> list[float]:
    """T ← T L⁻ᵀ in place, so that C_JJ = I and c_Jτ = y; returns r̄ T at the new T."""
    gram, _, t = s
    q = len(y)
    g = _inverse_lower(low)
    for i in range(q):  # (T Gᵀ)_ij = Σ_{i ≤ m ≤ j} T_im G_jm; right to left reads old T_i·
        ti = t[i]
        for j in range(q - 1, i - 1, -1):
            acc = ti[i] * g[j][i]
            for m in range(i + 1, j + 1):
                acc += ti[m] * g[j][m]
            ti[j] = acc
    for a in range(q):
        for b in range(q):
            gram[a][b] = 1.0 if a == b else 0.0
        gram[a][q] = gram[q][a] = y[a]
    return _times_lower_t(rp, g)


def _times_lower_t(u: Sequence[float], g: Matrix) -> list[float]:
    """u Gᵀ for lower-triangular G: (u Gᵀ)_j = Σ_{m ≤ j} u_m G_jm."""
    out = []
    for j, gj in enumerate(g):
        acc = u[0] * gj[0]
        for m in range(1, j + 1):
            acc += u[m] * gj[m]
        out.append(acc)
    return out


def solve_raw(s: Whitened, lay: Layout) -> Solved:
    """(θ̂, SS_res) without an intercept, None if deficient (docs/model.md).

    With r̄' = r̄ T: (C + n r̄' r̄'ᵀ) x = c_Jτ + n τ̄ r̄' by Cholesky, θ = T x, and
    SS_res = ‖ẽ − Z̃x‖² + n (τ̄ − r̄'ᵀx)², both parts from centred sums. T is kept until the
    next refactorisation.
    """
    g, mean, t = s
    q, nf, te = len(t), lay.nf, mean[-1]
    rp = _times_upper(mean, t)
    a = [[g[i][j] + nf * rp[i] * rp[j] for j in range(i + 1)] for i in range(q)]  # lower
    low = cholesky(a, q, _pivot_tol(a, q))
    if low is None:
        return None
    x = _back(low, _forward(low, [g[i][q] + nf * te * rp[i] for i in range(q)]))
    quad = g[q][q]  # ‖ẽ − Z̃x‖² = c_ττ + Σ_i x_i (C_ii x_i − 2 c_iτ + Σ_{j<i} 2 C_ij x_j)
    for i in range(q):
        inner = g[i][i] * x[i] - 2.0 * g[i][q]
        for j in range(i):
            inner += 2.0 * g[j][i] * x[j]
        quad += x[i] * inner
    off = te  # τ̄ − r̄'ᵀx
    for i in range(q):
        off -= rp[i] * x[i]
    return tuple(_times_vector(t, x)), max(quad, 0.0) + nf * off * off


def _whiten_centred(
    cen: Matrix, ref: Sequence[float], nf: float, cols: tuple[int, ...]
) -> Matrix | None:
    return whitener(cen, ref, nf, cols, centred=True)


def _whiten_raw(
    cen: Matrix, ref: Sequence[float], nf: float, cols: tuple[int, ...]
) -> Matrix | None:
    return whitener(cen, ref, nf, cols, centred=False)


#: The loops, for any p: with an intercept column, and without.
CENTRED = Kernel(_whiten_centred, slide, solve_centred)
RAW = Kernel(_whiten_raw, slide, solve_raw)

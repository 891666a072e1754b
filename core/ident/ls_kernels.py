"""The window least-squares step written out for the contact models' shapes (docs/model.md,
"Primary contacts" and "Segmentation tests").

Three shapes cover every fitted model in core/model/regressors.py:

- p = 4, intercept column 1: corner_on_table, φ = [X, 1, −sin θ, −cos θ]; the fitted
  columns J = (0, 2, 3) are z indices 0, 1, 2 and τ is index 3;
- p = 2, no intercept: hole_corner_on_peg_side, φ = [cos θ, sin θ]; J = (0, 1), τ index 2;
- p = 1, intercept column 0: a single unknown, φ = [1]; no fitted column, τ index 0.

Each function is the loop of core/ident/ls_loops.py of the same name with the loops
unrolled: the same operations on the same operands in the same order, so the same bits
(tests/core/test_ls_kernels.py drives both on the same rows). Names: ``c_ab`` the whitened
centred Gram matrix C (upper triangle), ``r_i`` the window means of the fitted columns and
``te`` τ̄, ``t_ij`` the whitening T (upper), ``l_ij`` a Cholesky factor (lower).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from propid.core.ident.ls_loops import (
    CONST_TOL,
    PIVOT_TOL,
    WHITEN_TOL,
    Kernel,
    Layout,
    Matrix,
    Row,
    Solved,
    Whitened,
)

_sqrt = math.sqrt


# -- p = 4, intercept column 1: [X, 1, −sin θ, −cos θ] ---------------------------------------


def whiten_p4_k1(
    cen: Matrix, ref: Sequence[float], nf: float, cols: tuple[int, ...]
) -> Matrix | None:
    """T (upper) with Tᵀ B T = I for the centred Gram matrix B of columns 0, 2, 3
    (ls_loops.whitener): K = diag(B)^(−½), K B K = L Lᵀ, T = K L⁻ᵀ; None if a column is
    (numerically) constant, Σ d² ≤ 1e-24 n r², or a pivot is below 1e-14."""
    r0, r2, r3 = ref[0], ref[2], ref[3]
    c0, _, c2, c3, _ = cen  # rows of the (p + 1)×(p + 1) matrix; B reads its lower triangle
    b00, b10, b11, b20, b21, b22 = c0[0], c2[0], c2[2], c3[0], c3[2], c3[3]
    if not b00 > CONST_TOL * nf * r0 * r0:
        return None
    if not b11 > CONST_TOL * nf * r2 * r2:
        return None
    if not b22 > CONST_TOL * nf * r3 * r3:
        return None
    k0, k1, k2 = 1.0 / _sqrt(b00), 1.0 / _sqrt(b11), 1.0 / _sqrt(b22)
    # K B K = L Lᵀ (lower triangle)
    v = b00 * k0 * k0
    if not v > WHITEN_TOL:
        return None
    l00 = _sqrt(v)
    l10 = b10 * k1 * k0 / l00
    v = b11 * k1 * k1 - l10 * l10
    if not v > WHITEN_TOL:
        return None
    l11 = _sqrt(v)
    l20 = b20 * k2 * k0 / l00
    l21 = (b21 * k2 * k1 - l20 * l10) / l11
    v = b22 * k2 * k2 - l20 * l20 - l21 * l21
    if not v > WHITEN_TOL:
        return None
    l22 = _sqrt(v)
    # W = L⁻ᵀ (upper), column by column: W_jj = 1/L_jj, W_ij = −(Σ_{i<m≤j} L_mi W_mj)/L_ii
    w00 = 1.0 / l00
    w11 = 1.0 / l11
    w01 = -(l10 * w11) / l00
    w22 = 1.0 / l22
    w12 = -(l21 * w22) / l11
    w02 = -(l10 * w12 + l20 * w22) / l00
    # T = K W
    return [[w00 * k0, w01 * k0, w02 * k0], [0.0, w11 * k1, w12 * k1], [0.0, 0.0, w22 * k2]]


def slide_p4_k1(s: Whitened, new: Row, old: Row, lay: Layout) -> None:
    """Replace row ``old`` by ``new`` (ls_loops.slide): C' = C + w δᵀ + δ wᵀ, means += Δφ/n."""
    gram, mean, t = s
    (c00, c01, c02, c03), (_, c11, c12, c13), (_, _, c22, c23), (_, _, _, c33) = gram
    r0, r1, r2, te = mean
    (t00, t01, t02), (_, t11, t12), (_, _, t22) = t
    a0, _, a2, a3, a_tau = new  # rows (X, 1, −sin θ, −cos θ, Y)
    b0, _, b2, b3, b_tau = old
    h = lay.half
    # u = φ_J,new − r̄, v = φ_J,old − r̄ (columns 0, 2, 3)
    u0, u1, u2 = a0 - r0, a2 - r1, a3 - r2
    v0, v1, v2 = b0 - r0, b2 - r1, b3 - r2
    # z = (u T, τ_new − τ̄), o = (v T, τ_old − τ̄): the two rows in z coordinates
    z0 = u0 * t00
    z1 = u0 * t01 + u1 * t11
    z2 = u0 * t02 + u1 * t12 + u2 * t22
    z3 = a_tau - te
    o0 = v0 * t00
    o1 = v0 * t01 + v1 * t11
    o2 = v0 * t02 + v1 * t12 + v2 * t22
    o3 = b_tau - te
    # δ = z − o, w = o + ½(1 − 1/n) δ
    d0, d1, d2, d3 = z0 - o0, z1 - o1, z2 - o2, z3 - o3
    w0, w1, w2, w3 = o0 + h * d0, o1 + h * d1, o2 + h * d2, o3 + h * d3
    # C' = C + w δᵀ + δ wᵀ
    c00 = c00 + w0 * d0 + d0 * w0
    c01 = c01 + w0 * d1 + d0 * w1
    c02 = c02 + w0 * d2 + d0 * w2
    c03 = c03 + w0 * d3 + d0 * w3
    c11 = c11 + w1 * d1 + d1 * w1
    c12 = c12 + w1 * d2 + d1 * w2
    c13 = c13 + w1 * d3 + d1 * w3
    c22 = c22 + w2 * d2 + d2 * w2
    c23 = c23 + w2 * d3 + d2 * w3
    c33 = c33 + w3 * d3 + d3 * w3
    gram[0] = [c00, c01, c02, c03]
    gram[1] = [c01, c11, c12, c13]
    gram[2] = [c02, c12, c22, c23]
    gram[3] = [c03, c13, c23, c33]
    # the means follow the window: r̄ += (u − v)/n, τ̄ += (τ_new − τ_old)/n
    inv = lay.inv
    mean[:] = (
        r0 + (u0 - v0) * inv,
        r1 + (u1 - v1) * inv,
        r2 + (u2 - v2) * inv,
        te + (a_tau - b_tau) * inv,
    )


def solve_p4_k1(s: Whitened, lay: Layout) -> Solved:
    """(θ̂, SS_res) (ls_loops.solve_centred): C_JJ = L Lᵀ, y = L⁻¹ c_Jτ,
    SS_res = c_ττ − ‖y‖², Lᵀ x = y, θ_J = T x, θ_1 = (τ̄ − r̄ T x) / φ_1."""
    gram, mean, t = s
    (c00, c01, c02, c03), (_, c11, c12, c13), (_, _, c22, c23), (_, _, _, c33) = gram
    r0, r1, r2, te = mean
    (t00, t01, t02), (_, t11, t12), (_, _, t22) = t
    # r̄' = r̄ T
    rp0 = r0 * t00
    rp1 = r0 * t01 + r1 * t11
    rp2 = r0 * t02 + r1 * t12 + r2 * t22
    # C_JJ = L Lᵀ; a pivot L_ii² not above 1e-10 of the mean diagonal: deficient
    tol = PIVOT_TOL * (c00 + c11 + c22) / 3
    if not c00 > tol:
        return None
    l00 = _sqrt(c00)
    l10 = c01 / l00
    v = c11 - l10 * l10
    if not v > tol:
        return None
    l11 = _sqrt(v)
    l20 = c02 / l00
    l21 = (c12 - l20 * l10) / l11
    v = c22 - l20 * l20 - l21 * l21
    if not v > tol:
        return None
    l22 = _sqrt(v)
    # L y = c_Jτ
    y0 = c03 / l00
    y1 = (c13 - l10 * y0) / l11
    y2 = (c23 - l20 * y0 - l21 * y1) / l22
    # SS_res = c_ττ − ‖y‖² (the Schur complement)
    ss_res = c33 - y0 * y0 - y1 * y1 - y2 * y2
    if not (0.5 < l00 < 2.0 and 0.5 < l11 < 2.0 and 0.5 < l22 < 2.0):
        # C_JJ drifted from I: T ← T L⁻ᵀ, then x = y
        low = (l00, l10, l11, l20, l21, l22)
        rp0, rp1, rp2 = _rewhiten_p4_k1(s, low, y0, y1, y2, rp0, rp1, rp2)
        (t00, t01, t02), (_, t11, t12), (_, _, t22) = t
        x0, x1, x2 = y0, y1, y2
    else:  # Lᵀ x = y
        x2 = y2 / l22
        x1 = (y1 - l21 * x2) / l11
        x0 = (y0 - l10 * x1 - l20 * x2) / l00
    # θ_1 = (τ̄ − r̄' x) / φ_1; θ_J = T x
    th1 = (te - rp0 * x0 - rp1 * x1 - rp2 * x2) / lay.intercept_value
    th0 = t00 * x0 + t01 * x1 + t02 * x2
    th2 = t11 * x1 + t12 * x2
    th3 = t22 * x2
    return (th0, th1, th2, th3), ss_res


def _rewhiten_p4_k1(
    s: Whitened,
    low: tuple[float, float, float, float, float, float],
    y0: float,
    y1: float,
    y2: float,
    rp0: float,
    rp1: float,
    rp2: float,
) -> tuple[float, float, float]:
    """T ← T L⁻ᵀ in place so that C_JJ = I and c_Jτ = y (ls_loops.rewhiten); returns
    r̄' = r̄ T at the new T. ``low``: L's lower triangle row by row."""
    gram, _, t = s
    l00, l10, l11, l20, l21, l22 = low
    # G = L⁻¹ (lower): G_ii = 1/L_ii, G_ij = −(Σ_{j ≤ m < i} L_im G_mj) G_ii
    g00 = 1.0 / l00
    g11 = 1.0 / l11
    g10 = -(l10 * g00) * g11
    g22 = 1.0 / l22
    g21 = -(l21 * g11) * g22
    g20 = -(l20 * g00 + l21 * g10) * g22
    # T ← T Gᵀ: (T Gᵀ)_ij = Σ_{i ≤ m ≤ j} T_im G_jm
    (t00, t01, t02), (_, t11, t12), (_, _, t22) = t
    t[0] = [t00 * g00, t00 * g10 + t01 * g11, t00 * g20 + t01 * g21 + t02 * g22]
    t[1] = [0.0, t11 * g11, t11 * g21 + t12 * g22]
    t[2] = [0.0, 0.0, t22 * g22]
    # C_JJ = I, c_Jτ = y; c_ττ unchanged
    c33 = gram[3][3]
    gram[0] = [1.0, 0.0, 0.0, y0]
    gram[1] = [0.0, 1.0, 0.0, y1]
    gram[2] = [0.0, 0.0, 1.0, y2]
    gram[3] = [y0, y1, y2, c33]
    # r̄' ← r̄' Gᵀ: (u Gᵀ)_j = Σ_{m ≤ j} u_m G_jm
    return rp0 * g00, rp0 * g10 + rp1 * g11, rp0 * g20 + rp1 * g21 + rp2 * g22


# -- p = 2, no intercept: [cos θ, sin θ] -----------------------------------------------------


def whiten_p2(cen: Matrix, ref: Sequence[float], nf: float, cols: tuple[int, ...]) -> Matrix | None:
    """T (upper) with Tᵀ B T = I for the raw Gram matrix B = C + n r̄ r̄ᵀ of columns 0, 1
    (ls_loops.whitener): K = diag(B)^(−½), K B K = L Lᵀ, T = K L⁻ᵀ; None if a column is
    all zero or a pivot is below 1e-14."""
    r0, r1 = ref[0], ref[1]
    (c00, _, _), (c10, c11, _), _ = cen  # B reads the lower triangle
    if not c00 + nf * r0 * r0 > 0.0:
        return None
    if not c11 + nf * r1 * r1 > 0.0:
        return None
    b00 = c00 + nf * r0 * r0
    b10 = c10 + nf * r1 * r0
    b11 = c11 + nf * r1 * r1
    k0, k1 = 1.0 / _sqrt(b00), 1.0 / _sqrt(b11)
    # K B K = L Lᵀ (lower triangle)
    v = b00 * k0 * k0
    if not v > WHITEN_TOL:
        return None
    l00 = _sqrt(v)
    l10 = b10 * k1 * k0 / l00
    v = b11 * k1 * k1 - l10 * l10
    if not v > WHITEN_TOL:
        return None
    l11 = _sqrt(v)
    # W = L⁻ᵀ (upper); T = K W
    w00 = 1.0 / l00
    w11 = 1.0 / l11
    w01 = -(l10 * w11) / l00
    return [[w00 * k0, w01 * k0], [0.0, w11 * k1]]


def slide_p2(s: Whitened, new: Row, old: Row, lay: Layout) -> None:
    """Replace row ``old`` by ``new`` (ls_loops.slide): C' = C + w δᵀ + δ wᵀ, means += Δφ/n."""
    gram, mean, t = s
    (c00, c01, c02), (_, c11, c12), (_, _, c22) = gram
    r0, r1, te = mean
    (t00, t01), (_, t11) = t
    a0, a1, a_tau = new  # rows (cos θ, sin θ, τ)
    b0, b1, b_tau = old
    h = lay.half
    # u = φ_new − r̄, v = φ_old − r̄
    u0, u1 = a0 - r0, a1 - r1
    v0, v1 = b0 - r0, b1 - r1
    # z = (u T, τ_new − τ̄), o = (v T, τ_old − τ̄)
    z0 = u0 * t00
    z1 = u0 * t01 + u1 * t11
    z2 = a_tau - te
    o0 = v0 * t00
    o1 = v0 * t01 + v1 * t11
    o2 = b_tau - te
    # δ = z − o, w = o + ½(1 − 1/n) δ
    d0, d1, d2 = z0 - o0, z1 - o1, z2 - o2
    w0, w1, w2 = o0 + h * d0, o1 + h * d1, o2 + h * d2
    # C' = C + w δᵀ + δ wᵀ
    c00 = c00 + w0 * d0 + d0 * w0
    c01 = c01 + w0 * d1 + d0 * w1
    c02 = c02 + w0 * d2 + d0 * w2
    c11 = c11 + w1 * d1 + d1 * w1
    c12 = c12 + w1 * d2 + d1 * w2
    c22 = c22 + w2 * d2 + d2 * w2
    gram[0] = [c00, c01, c02]
    gram[1] = [c01, c11, c12]
    gram[2] = [c02, c12, c22]
    # r̄ += (u − v)/n, τ̄ += (τ_new − τ_old)/n
    inv = lay.inv
    mean[:] = (r0 + (u0 - v0) * inv, r1 + (u1 - v1) * inv, te + (a_tau - b_tau) * inv)


def solve_p2(s: Whitened, lay: Layout) -> Solved:
    """(θ̂, SS_res) (ls_loops.solve_raw): with r̄' = r̄ T, (C + n r̄' r̄'ᵀ) x = c_Jτ + n τ̄ r̄'
    by Cholesky, θ = T x, SS_res = ‖ẽ − Z̃x‖² + n (τ̄ − r̄'ᵀx)²."""
    gram, mean, t = s
    (c00, c01, c02), (_, c11, c12), (_, _, c22) = gram
    r0, r1, te = mean
    (t00, t01), (_, t11) = t
    nf = lay.nf
    # r̄' = r̄ T
    rp0 = r0 * t00
    rp1 = r0 * t01 + r1 * t11
    # A = C_JJ + n r̄' r̄'ᵀ (lower triangle) = L Lᵀ
    a00 = c00 + nf * rp0 * rp0
    a10 = c01 + nf * rp1 * rp0
    a11 = c11 + nf * rp1 * rp1
    tol = PIVOT_TOL * (a00 + a11) / 2
    if not a00 > tol:
        return None
    l00 = _sqrt(a00)
    l10 = a10 / l00
    v = a11 - l10 * l10
    if not v > tol:
        return None
    l11 = _sqrt(v)
    # L e = c_Jτ + n τ̄ r̄', then Lᵀ x = e
    e0 = (c02 + nf * te * rp0) / l00
    e1 = (c12 + nf * te * rp1 - l10 * e0) / l11
    x1 = e1 / l11
    x0 = (e0 - l10 * x1) / l00
    # ‖ẽ − Z̃x‖² = c_ττ + Σ_i x_i (C_ii x_i − 2 c_iτ + Σ_{j<i} 2 C_ij x_j)
    quad = c22 + x0 * (c00 * x0 - 2.0 * c02) + x1 * (c11 * x1 - 2.0 * c12 + 2.0 * c01 * x0)
    off = te - rp0 * x0 - rp1 * x1  # τ̄ − r̄'ᵀx
    return (t00 * x0 + t01 * x1, t11 * x1), max(quad, 0.0) + nf * off * off


# -- p = 1, intercept column 0: φ = [1] ------------------------------------------------------


def whiten_p1_k0(
    cen: Matrix, ref: Sequence[float], nf: float, cols: tuple[int, ...]
) -> Matrix | None:
    """No fitted column: T is 0×0."""
    return []


def slide_p1_k0(s: Whitened, new: Row, old: Row, lay: Layout) -> None:
    """Replace row ``old`` by ``new`` (ls_loops.slide): c_ττ' = c_ττ + 2 w δ, τ̄ += Δτ/n."""
    gram, mean, _ = s
    te = mean[0]
    z0 = new[1] - te
    o0 = old[1] - te
    d0 = z0 - o0
    w0 = o0 + lay.half * d0
    c = gram[0]
    c[0] = c[0] + w0 * d0 + d0 * w0
    mean[0] = te + (new[1] - old[1]) * lay.inv


def solve_p1_k0(s: Whitened, lay: Layout) -> Solved:
    """(θ̂, SS_res) (ls_loops.solve_centred): θ = τ̄ / φ_0, SS_res = c_ττ."""
    return (s.mean[0] / lay.intercept_value,), s.gram[0][0]


#: (p, intercept column or None) → the straight-line kernel of that shape.
KERNELS: dict[tuple[int, int | None], Kernel] = {
    (4, 1): Kernel(whiten_p4_k1, slide_p4_k1, solve_p4_k1),
    (2, None): Kernel(whiten_p2, slide_p2, solve_p2),
    (1, 0): Kernel(whiten_p1_k0, slide_p1_k0, solve_p1_k0),
}

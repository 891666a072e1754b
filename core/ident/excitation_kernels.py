"""The excitation window's Gram update and condition bound written out for p = 4
(corner_on_table) and p = 2 (hole_corner_on_peg_side), the fitted models' shapes.

Each function is :class:`~propid.core.ident.acceptance.ExcitationWindow`'s loop of the same
purpose unrolled: the same operations on the same operands in the same order, so the same
bits (tests/core/test_ls_kernels.py drives both on the same rows). ``g`` holds the upper
triangle of G = ΦᵀΦ row by row: for p = 4, g = [G00, G01, G02, G03, G11, G12, G13, G22, G23,
G33]; for p = 2, g = [G00, G01, G11].

The bound (acceptance.py): with C = D⁻¹ᐟ² G D⁻¹ᐟ² (unit diagonal) = L Lᵀ,
cond² ≤ λ_max · ‖L⁻¹‖_F² with λ_max ≤ max_i Σ_j |C_ij| (Gershgorin); inf when G is
(numerically) singular.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import NamedTuple

_sqrt = math.sqrt
_INF = math.inf
#: Smallest accepted Cholesky pivot of C (as ExcitationWindow.bound).
_TOL = 1e-15


class ExcitationKernel(NamedTuple):
    """``push(g, a, b)`` = G + a aᵀ − b bᵀ (first p entries of the rows a, b);
    ``bound(g)`` the condition bound of G."""

    push: Callable[[list[float], Sequence[float], Sequence[float]], list[float]]
    bound: Callable[[list[float]], float]


def push_p4(g: list[float], a: Sequence[float], b: Sequence[float]) -> list[float]:
    """G + a aᵀ − b bᵀ, upper triangle, p = 4."""
    g00, g01, g02, g03, g11, g12, g13, g22, g23, g33 = g
    a0, a1, a2, a3 = a[0], a[1], a[2], a[3]
    b0, b1, b2, b3 = b[0], b[1], b[2], b[3]
    return [
        g00 + a0 * a0 - b0 * b0,
        g01 + a0 * a1 - b0 * b1,
        g02 + a0 * a2 - b0 * b2,
        g03 + a0 * a3 - b0 * b3,
        g11 + a1 * a1 - b1 * b1,
        g12 + a1 * a2 - b1 * b2,
        g13 + a1 * a3 - b1 * b3,
        g22 + a2 * a2 - b2 * b2,
        g23 + a2 * a3 - b2 * b3,
        g33 + a3 * a3 - b3 * b3,
    ]


def bound_p4(g: list[float]) -> float:
    """Upper bound on cond(column-scaled Φ), p = 4."""
    g00, g01, g02, g03, g11, g12, g13, g22, g23, g33 = g
    if not (g00 > 0.0 and g11 > 0.0 and g22 > 0.0 and g33 > 0.0):
        return _INF
    s0, s1, s2, s3 = 1.0 / _sqrt(g00), 1.0 / _sqrt(g11), 1.0 / _sqrt(g22), 1.0 / _sqrt(g33)
    # C = D^(-1/2) G D^(-1/2), unit diagonal
    c01, c02, c03 = g01 * s0 * s1, g02 * s0 * s2, g03 * s0 * s3
    c12, c13, c23 = g12 * s1 * s2, g13 * s1 * s3, g23 * s2 * s3
    # Gershgorin: λ_max ≤ max_i Σ_j |C_ij| (C_ii = 1), each row summed left to right
    lmax = max(
        1.0 + abs(c01) + abs(c02) + abs(c03),
        abs(c01) + 1.0 + abs(c12) + abs(c13),
        abs(c02) + abs(c12) + 1.0 + abs(c23),
        abs(c03) + abs(c13) + abs(c23) + 1.0,
    )
    # C = L Lᵀ (C_00 = 1 passes the pivot test)
    l00 = _sqrt(1.0)
    l10 = c01 / l00
    v = 1.0 - l10 * l10
    if not v > _TOL:
        return _INF
    l11 = _sqrt(v)
    l20 = c02 / l00
    l21 = (c12 - l20 * l10) / l11
    v = 1.0 - l20 * l20 - l21 * l21
    if not v > _TOL:
        return _INF
    l22 = _sqrt(v)
    l30 = c03 / l00
    l31 = (c13 - l30 * l10) / l11
    l32 = (c23 - l30 * l20 - l31 * l21) / l22
    v = 1.0 - l30 * l30 - l31 * l31 - l32 * l32
    if not v > _TOL:
        return _INF
    l33 = _sqrt(v)
    # X = L⁻¹ column by column: X_ij = (δ_ij − Σ_{j ≤ m < i} L_im X_mj) / L_ii
    x00 = 1.0 / l00
    x10 = (0.0 - l10 * x00) / l11
    x20 = (0.0 - l20 * x00 - l21 * x10) / l22
    x30 = (0.0 - l30 * x00 - l31 * x10 - l32 * x20) / l33
    x11 = 1.0 / l11
    x21 = (0.0 - l21 * x11) / l22
    x31 = (0.0 - l31 * x11 - l32 * x21) / l33
    x22 = 1.0 / l22
    x32 = (0.0 - l32 * x22) / l33
    x33 = 1.0 / l33
    # ‖L⁻¹‖_F², column by column
    frob = (
        x00 * x00 + x10 * x10 + x20 * x20 + x30 * x30
        + x11 * x11 + x21 * x21 + x31 * x31
        + x22 * x22 + x32 * x32
        + x33 * x33
    )  # fmt: skip
    return _sqrt(lmax * frob)


def push_p2(g: list[float], a: Sequence[float], b: Sequence[float]) -> list[float]:
    """G + a aᵀ − b bᵀ, upper triangle, p = 2."""
    g00, g01, g11 = g
    a0, a1 = a[0], a[1]
    b0, b1 = b[0], b[1]
    return [g00 + a0 * a0 - b0 * b0, g01 + a0 * a1 - b0 * b1, g11 + a1 * a1 - b1 * b1]


def bound_p2(g: list[float]) -> float:
    """Upper bound on cond(column-scaled Φ), p = 2."""
    g00, g01, g11 = g
    if not (g00 > 0.0 and g11 > 0.0):
        return _INF
    s0, s1 = 1.0 / _sqrt(g00), 1.0 / _sqrt(g11)
    c01 = g01 * s0 * s1  # C = D^(-1/2) G D^(-1/2)
    lmax = max(1.0 + abs(c01), abs(c01) + 1.0)  # Gershgorin
    # C = L Lᵀ (C_00 = 1 passes the pivot test)
    l00 = _sqrt(1.0)
    l10 = c01 / l00
    v = 1.0 - l10 * l10
    if not v > _TOL:
        return _INF
    l11 = _sqrt(v)
    # X = L⁻¹; ‖X‖_F² column by column
    x00 = 1.0 / l00
    x10 = (0.0 - l10 * x00) / l11
    x11 = 1.0 / l11
    return _sqrt(lmax * (x00 * x00 + x10 * x10 + x11 * x11))


#: p → the straight-line push and bound of that shape.
EXCITATION_KERNELS: dict[int, ExcitationKernel] = {
    4: ExcitationKernel(push_p4, bound_p4),
    2: ExcitationKernel(push_p2, bound_p2),
}

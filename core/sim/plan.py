"""Peg-in-hole kinematics the simulated operator plans with (table frame of
:mod:`propid.core.sim.contact`: origin H_l, u along the table, v up, ψ = θ − atan M).

With the peg's left side on H_l at distance ``d`` from the peg's bottom (contact A: H_l at
tool point (−w/2, d − L)), the tip is ``H_l − R(ψ)(−w/2, d − L)`` and the right bottom
corner is at ``u = w cos ψ + d sin ψ``; it meets the right wall (contact B) when
``d = d_B(ψ) = (W_h − w cos ψ)/sin ψ``. With both contacts held, c_left is ``d cos ψ``
below the surface, so it reaches the bottom at the *seat angle* ψ* where
``(W_h − w cos ψ) cot ψ = D``; below ψ* the peg seats (c_right on the wall, c_left on the
bottom) and clears H_l.
"""

from __future__ import annotations

import math

from propid.core.model.properties import Geometry


def tip_for(pu: float, pv: float, psi: float, xt: float, yt: float) -> tuple[float, float]:
    """Tip position that puts the peg point (xt, yt) (tool frame) at (pu, pv)."""
    c, s = math.cos(psi), math.sin(psi)
    return pu - (xt * c - yt * s), pv - (xt * s + yt * c)


def wall_depth(g: Geometry, psi: float) -> float:
    """d_B(ψ): distance from the peg's bottom to H_l along its left side with A and B held."""
    return (g.hole_width - g.peg_width * math.cos(psi)) / math.sin(psi)


def seat_angle(g: Geometry) -> float:
    """ψ* (rad): the tilt at which the two-contact peg touches the hole bottom."""

    def f(psi: float) -> float:
        return (g.hole_width - g.peg_width * math.cos(psi)) / math.tan(psi) - g.hole_depth

    lo, hi = math.radians(0.5), math.radians(85.0)
    if f(lo) * f(hi) > 0:
        return math.nan
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if f(lo) * f(mid) <= 0:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def smoothstep(s: float) -> float:
    """0 → 1 with zero slope at both ends, clamped."""
    if s <= 0.0:
        return 0.0
    if s >= 1.0:
        return 1.0
    return s * s * (3.0 - 2.0 * s)

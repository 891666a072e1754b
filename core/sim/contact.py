"""Penalty contacts between the held peg and the table with its hole (docs/model.md 'Geometry').

Everything is computed in the *table frame*: origin at the hole's top-left corner H_l = (α, β),
u along the table tangent t = (1, M)/√(1+M²), v along its upward normal. There the table
surface is v = 0, the hole is u ∈ [0, W_h], v ∈ [−D, 0], its right wall u = W_h (the line
x + M y = ρ) and its bottom v = −D.

Pairs checked (only those geometrically possible for a peg held at its top):
- each bottom peg corner c_left, c_right against the table left and right of the hole, the
  hole's left wall, right wall and bottom (the peg's top corners sit in the gripper, far from
  the environment);
- each convex hole corner H_l, H_r against the peg's left side, right side and bottom edge.

Each active pair gives a normal force ``k·pen + c·(approach rate)``, clamped at ≥ 0, and a
regularised Coulomb friction ``−μ F_n v_t / √(v_t² + ε²)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from propid.core.errors import ConfigError
from propid.core.model.properties import Contact, Geometry
from propid.core.stream.raw import CONTACT_BITS

BIT_TABLE = CONTACT_BITS[Contact.CORNER_ON_TABLE]
BIT_A = CONTACT_BITS[Contact.HOLE_CORNER_ON_PEG_SIDE]
BIT_B = CONTACT_BITS[Contact.PEG_CORNER_ON_RIGHT_WALL]
BIT_BOTTOM = CONTACT_BITS[Contact.PEG_CORNER_ON_BOTTOM]
BIT_SIDE = CONTACT_BITS[Contact.PEG_SIDE_ON_RIGHT_WALL]

# Surfaces a peg corner can touch (internal codes).
_TABLE_L, _LEFT_WALL, _BOTTOM, _RIGHT_WALL, _TABLE_R = 1, 2, 4, 8, 16


@dataclass(frozen=True)
class ContactConfig:
    """Penalty contact parameters: stiffness N/m, damping N·s/m, Coulomb μ, and the
    regularisation velocity ε (m/s) below which friction is viscous."""

    stiffness: float = 2.0e5
    damping: float = 40.0
    friction: float = 0.15
    slip_velocity: float = 5.0e-3

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"contact.{f.name}", "a finite number >= 0", v)
        if self.stiffness <= 0 or self.slip_velocity <= 0:
            raise ConfigError("contact", "stiffness > 0 and slip_velocity > 0", self)


class TableFrame:
    """World ↔ table-frame transforms for a geometry (rotation by φ = atan M about H_l)."""

    def __init__(self, g: Geometry) -> None:
        n = math.sqrt(1.0 + g.table_slope * g.table_slope)
        self.c = 1.0 / n
        self.s = g.table_slope / n
        self.phi = math.atan(g.table_slope)
        self.ox = g.hole_corner_x
        self.oy = g.hole_corner_y
        self.width = g.hole_width
        self.depth = g.hole_depth

    def to_table(self, x: float, y: float) -> tuple[float, float]:
        dx, dy = x - self.ox, y - self.oy
        return dx * self.c + dy * self.s, -dx * self.s + dy * self.c

    def to_world(self, u: float, v: float) -> tuple[float, float]:
        return self.ox + u * self.c - v * self.s, self.oy + u * self.s + v * self.c


class ContactModel:
    """Contact wrench on the peg for a tip pose and velocity (world frame)."""

    def __init__(self, geometry: Geometry, config: ContactConfig | None = None) -> None:
        cfg = config if config is not None else ContactConfig()
        self.config = cfg
        self.frame = TableFrame(geometry)
        self._hw = 0.5 * geometry.peg_width
        self._len = geometry.peg_length
        self.max_penetration = 0.0

    def wrench(
        self, x: float, y: float, th: float, vx: float, vy: float, om: float
    ) -> tuple[float, float, float, int]:
        """(Fx, Fy, torque about the tip, contact bit mask) acting on the peg (N, N·m)."""
        fr = self.frame
        c, s = fr.c, fr.s
        dx = x - fr.ox
        dy = y - fr.oy
        tu = dx * c + dy * s
        tv = dy * c - dx * s
        hw = self._hw
        ln = self._len
        if tv > ln + hw:  # far above the table: nothing can touch
            return 0.0, 0.0, 0.0, 0
        vu = vx * c + vy * s
        vv = vy * c - vx * s
        psi = th - fr.phi
        cp = math.cos(psi)
        sp = math.sin(psi)
        ax = ln * sp
        ay = -ln * cp
        bx = hw * cp
        by = hw * sp
        # bottom corners: r = R(ψ)(∓w/2, −L)
        acc = (0.0, 0.0, 0.0)
        acc, kl = self._bottom_corner(ax - bx, ay - by, tu, tv, vu, vv, om, acc)
        acc, kr = self._bottom_corner(ax + bx, ay + by, tu, tv, vu, vv, om, acc)
        mask = 0
        if kl & _TABLE_L:
            mask |= BIT_TABLE
        if (kl | kr) & _BOTTOM:
            mask |= BIT_BOTTOM
        if tv < 0.0 or tv + ay < hw:  # hole corners against the peg edges
            acc, mask = self._hole_corners(tu, tv, vu, vv, om, cp, sp, acc, mask, kr)
        if kr & _RIGHT_WALL and not mask & BIT_SIDE:
            mask |= BIT_B
        fu, fv, tq = acc
        return fu * c - fv * s, fu * s + fv * c, tq, mask

    def _bottom_corner(
        self,
        rx: float,
        ry: float,
        tu: float,
        tv: float,
        vu: float,
        vv: float,
        om: float,
        acc: tuple[float, float, float],
    ) -> tuple[tuple[float, float, float], int]:
        """A bottom corner at r = (rx, ry) from the tip (frame coordinates): the force and
        torque it adds to ``acc`` (fu, fv, τ) and what it touches."""
        if not tv + ry < 0.0:
            return acc, 0
        cfg, fr = self.config, self.frame
        gu, gv, kind, pen = _corner(
            tu + rx, tv + ry, vu - om * ry, vv + om * rx, fr.width, fr.depth,
            cfg.stiffness, cfg.damping, cfg.friction, cfg.slip_velocity,
        )  # fmt: skip
        self.max_penetration = max(self.max_penetration, pen)
        fu, fv, tq = acc
        return (fu + gu, fv + gv, tq + (rx * gv - ry * gu)), kind

    def _hole_corners(
        self,
        tu: float,
        tv: float,
        vu: float,
        vv: float,
        om: float,
        cp: float,
        sp: float,
        acc: tuple[float, float, float],
        mask: int,
        kr: int,
    ) -> tuple[tuple[float, float, float], int]:
        """The hole's top corners against the peg's edges: force and torque added to
        ``acc``, contact bits added to ``mask`` (``kr``: what the right corner touches)."""
        cfg, hw, ln = self.config, self._hw, self._len
        fu, fv, tq = acc
        for hu, bit_left, bit_right in ((0.0, BIT_A, 0), (self.frame.width, 0, BIT_SIDE)):
            ru = hu - tu
            rv = -tv
            xt = ru * cp + rv * sp
            yt = rv * cp - ru * sp
            if -hw < xt < hw and -ln < yt < 0.0:
                gu, gv, edge = _hole_corner(
                    xt, yt, cp, sp, vu - om * rv, vv + om * ru, hw, ln,
                    cfg.stiffness, cfg.damping, cfg.friction, cfg.slip_velocity,
                )  # fmt: skip
                fu += gu
                fv += gv
                tq += ru * gv - rv * gu
                if edge == 1:
                    mask |= bit_left
                elif edge == 2 and bit_right and kr & _RIGHT_WALL:
                    mask |= bit_right
        return (fu, fv, tq), mask


def _friction(fn: float, vt: float, mu: float, eps: float) -> float:
    return -mu * fn * vt / math.sqrt(vt * vt + eps * eps)


def _corner(
    u: float,
    v: float,
    pu: float,
    pv: float,
    wh: float,
    dep: float,
    k: float,
    cd: float,
    mu: float,
    eps: float,
) -> tuple[float, float, int, float]:
    """Force on a peg corner at (u, v) moving at (pu, pv), table frame; (Fu, Fv, kinds, pen).

    Below the table level the free space is the hole rectangle; outside it the corner is
    pushed out through the nearest surface (quadrant rule at the hole's top corners)."""
    fu = fv = 0.0
    kinds = 0
    pen = 0.0
    if v >= 0.0:
        return fu, fv, kinds, pen
    bottom = v < -dep
    if u < 0.0:
        if v > u:  # closer to the table surface than to the left wall
            pen = -v
            fn = k * pen - cd * pv
            if fn > 0.0:
                return _friction(fn, pu, mu, eps), fn, _TABLE_L, pen
            return fu, fv, kinds, pen
        pen = -u
        fn = k * pen - cd * pu
        if fn > 0.0:
            fu += fn
            fv += _friction(fn, pv, mu, eps)
            kinds |= _LEFT_WALL
    elif u > wh:
        if v > wh - u:
            pen = -v
            fn = k * pen - cd * pv
            if fn > 0.0:
                return _friction(fn, pu, mu, eps), fn, _TABLE_R, pen
            return fu, fv, kinds, pen
        pen = u - wh
        fn = k * pen + cd * pu
        if fn > 0.0:
            fu -= fn
            fv += _friction(fn, pv, mu, eps)
            kinds |= _RIGHT_WALL
    if bottom:
        pb = -dep - v
        pen = max(pen, pb)
        fn = k * pb - cd * pv
        if fn > 0.0:
            fv += fn
            fu += _friction(fn, pu, mu, eps)
            kinds |= _BOTTOM
    return fu, fv, kinds, pen


def _hole_corner(
    xt: float,
    yt: float,
    cp: float,
    sp: float,
    pu: float,
    pv: float,
    hw: float,
    ln: float,
    k: float,
    cd: float,
    mu: float,
    eps: float,
) -> tuple[float, float, int]:
    """Force on the peg from a hole corner inside it at tool coords (xt, yt); the peg's
    material there moves at (pu, pv) (table frame). Edge codes: 1 left, 2 right, 3 bottom."""
    pl = xt + hw
    pr = hw - xt
    pb = yt + ln
    # Corner-on-corner tie-break: the bottom face wins only when clearly nearer (2×), so a
    # peg corner passing over a hole corner slides in along its side instead of jamming on
    # a penalty artefact.
    if pl <= pr and pl <= 2.0 * pb:
        nu, nv, edge, pen = -cp, -sp, 1, pl  # outward normal of the left side
    elif pr <= 2.0 * pb:
        nu, nv, edge, pen = cp, sp, 2, pr
    else:
        nu, nv, edge, pen = sp, -cp, 3, pb
    fn = k * pen + cd * (pu * nu + pv * nv)
    if fn <= 0.0:
        return 0.0, 0.0, 0
    tu_, tv_ = -nv, nu  # edge tangent
    ft = _friction(fn, pu * tu_ + pv * tv_, mu, eps)
    return -fn * nu + ft * tu_, -fn * nv + ft * tv_, edge

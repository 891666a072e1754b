"""Constraint regressors (docs/model.md 'Primary contacts'): exact data fits with zero residual."""

from __future__ import annotations

import math

import numpy as np
import pytest

from propid.core.model.properties import Contact, Geometry
from propid.core.model.regressors import DERIVED, MODELS, clearance, hole_width, rho_j


def _geom(m: float) -> Geometry:
    return Geometry(table_slope=m, hole_corner_y=m * 0.053 - 0.080)


def _pose_from_corner(cx: float, cy: float, th: float, corner: tuple[float, float]):
    """Tip (X, Y) with the tool-frame point ``corner`` at world (cx, cy)."""
    c, s = math.cos(th), math.sin(th)
    return cx - (c * corner[0] - s * corner[1]), cy - (s * corner[0] + c * corner[1])


@pytest.mark.parametrize("m", [0.0, 0.07, -0.04])
def test_corner_on_table_exact_fit_and_inverse_map(m: float) -> None:
    g = _geom(m)
    rng = np.random.default_rng(1)
    rows, taus = [], []
    model = MODELS[Contact.CORNER_ON_TABLE]
    for _ in range(40):
        th = 0.4 + 0.3 * rng.uniform(-1, 1)
        xc = rng.uniform(-0.06, 0.0)
        x, y = _pose_from_corner(xc, m * xc + g.table_offset, th, (-g.peg_width / 2, -g.peg_length))
        phi, tau = model.row(x, y, math.cos(th), math.sin(th), th, ())
        rows.append(phi)
        taus.append(tau)
        q = (m, g.table_offset, g.peg_width, g.peg_length)
        assert model.residual(x, y, math.cos(th), math.sin(th), th, q) < 1e-28
    theta, *_ = np.linalg.lstsq(np.array(rows), np.array(taus), rcond=None)
    props = dict(zip(model.estimates, model.to_props(tuple(theta), ()), strict=True))
    truth = g.as_properties()
    for k, v in props.items():
        assert v == pytest.approx(truth[k], abs=1e-9)
    res = np.array(taus) - np.array(rows) @ theta
    r2 = 1 - res @ res / np.sum((np.array(taus) - np.mean(taus)) ** 2)
    assert r2 == pytest.approx(1.0, abs=1e-9)


def test_hole_corner_on_peg_side_exact() -> None:
    g = _geom(0.03)
    model = MODELS[Contact.HOLE_CORNER_ON_PEG_SIDE]
    rows, taus = [], []
    for th in np.linspace(0.3, 0.9, 25):
        s_along = -0.02 * (th - 0.2)
        # the hole corner at tool-frame point (−w/2, s_along)
        x, y = _pose_from_corner(g.hole_corner_x, g.hole_corner_y, th, (-g.peg_width / 2, s_along))
        phi, tau = model.row(x, y, math.cos(th), math.sin(th), th, (g.peg_width,))
        rows.append(phi)
        taus.append(tau)
        q = (g.peg_width, g.hole_corner_x, g.hole_corner_y)
        assert model.residual(x, y, math.cos(th), math.sin(th), th, q) < 1e-28
    theta, *_ = np.linalg.lstsq(np.array(rows), np.array(taus), rcond=None)
    assert theta == pytest.approx([g.hole_corner_x, g.hole_corner_y], abs=1e-12)


def test_rho_j_and_bottom_depth_and_side() -> None:
    g = _geom(0.05)
    m = g.table_slope
    wall = MODELS[Contact.PEG_CORNER_ON_RIGHT_WALL]
    bottom = MODELS[Contact.PEG_CORNER_ON_BOTTOM]
    side = MODELS[Contact.PEG_SIDE_ON_RIGHT_WALL]
    for th in (0.1, 0.3, 0.6):
        # c_right on the wall x + M y = ρ at some height
        yw = -0.09
        x, y = _pose_from_corner(
            g.hole_right_wall - m * yw, yw, th, (g.peg_width / 2, -g.peg_length)
        )
        c, s = math.cos(th), math.sin(th)
        assert rho_j(x, y, c, s, g.peg_width, g.peg_length, m) == pytest.approx(g.hole_right_wall)
        assert wall.row(x, y, c, s, th, (g.peg_width, g.peg_length, m))[1] == pytest.approx(
            g.hole_right_wall, abs=1e-15
        )
    # lowest corner D below the table: place c_left D below along the normal
    k = math.sqrt(1 + m * m)
    th = 0.2 + math.atan(m)
    px = 0.07
    py = m * px + g.table_offset - g.hole_depth * k
    x, y = _pose_from_corner(px, py, th, (-g.peg_width / 2, -g.peg_length))
    q = (g.peg_width, g.peg_length, m, g.table_offset)
    assert bottom.row(x, y, math.cos(th), math.sin(th), th, q)[1] == pytest.approx(g.hole_depth)
    # flush on the right wall at θ = atan M: side residual zero
    th = math.atan(m)
    yw = -0.1
    x, y = _pose_from_corner(g.hole_right_wall - m * yw, yw, th, (g.peg_width / 2, -g.peg_length))
    qs = (g.peg_width, m, g.table_offset, g.hole_right_wall)
    assert side.residual(x, y, math.cos(th), math.sin(th), th, qs) < 1e-28
    # pushed past flush by δ, pivoting on the wall's top corner H_r: still on the side
    hx = (g.hole_right_wall - m * g.table_offset) / (1 + m * m)
    hy = m * hx + g.table_offset
    for d in (0.02, 0.06):
        tp = th - d
        cp, sp = math.cos(tp), math.sin(tp)
        # the tip such that H_r is on the right side at 20 mm above c_right
        x, y = _pose_from_corner(hx, hy, tp, (g.peg_width / 2, -g.peg_length + 0.02))
        assert side.residual(x, y, cp, sp, tp, qs) < 1e-28
    # seat: c_right on the wall at depth D, tilted δ above flush: ≈ (D·sin δ)²
    k = math.sqrt(1 + m * m)
    for d in (0.02, 0.1):
        tp = th + d
        wx = hx + m * g.hole_depth / k  # D below H_r along the wall, direction (−M, 1)/k
        wy = hy - g.hole_depth / k
        x, y = _pose_from_corner(wx, wy, tp, (g.peg_width / 2, -g.peg_length))
        r = math.sqrt(side.residual(x, y, math.cos(tp), math.sin(tp), tp, qs))
        assert r == pytest.approx(g.hole_depth * math.sin(d), rel=1e-9)


@pytest.mark.parametrize("contact", [c for c in Contact if MODELS[c].dtau is not None])
def test_dtau_matches_finite_differences(contact: Contact) -> None:
    model = MODELS[contact]
    g = _geom(0.04).as_properties()
    q = np.array([g[k] for k in model.needs])
    if q.size == 0:
        assert model.dtau(0.01, -0.02, 0.9, 0.4, 0.41, ()) == ()
        return
    x, y, th = 0.06, -0.05, 0.45
    c, s = math.cos(th), math.sin(th)
    d = np.array(model.dtau(x, y, c, s, th, tuple(q)))
    for i in range(q.size):
        h = 1e-7
        qp, qm = q.copy(), q.copy()
        qp[i] += h
        qm[i] -= h
        fd = (model.row(x, y, c, s, th, tuple(qp))[1] - model.row(x, y, c, s, th, tuple(qm))[1]) / (
            2 * h
        )
        assert d[i] == pytest.approx(fd, rel=1e-6, abs=1e-9)


def test_hole_width_matches_geometry() -> None:
    g = _geom(0.06)
    assert hole_width(g.hole_right_wall, g.hole_corner_x, g.hole_corner_y, g.table_slope) == (
        pytest.approx(g.hole_width)
    )
    assert DERIVED["hole_width"][1] is hole_width


def test_clearance_of_the_lowest_corner() -> None:
    """Height of the lowest peg corner above the table: 0 on the table, negative in the
    hole, the lift when lifted; None while the table or peg is unknown."""
    g = Geometry(table_slope=0.1)
    known = g.as_properties()
    th = 0.4
    c, s = math.cos(th), math.sin(th)
    w, ln, m, b = g.peg_width, g.peg_length, g.table_slope, g.table_offset
    cx = 0.01  # c_left (the lowest corner at θ > 0) on the table at x = 10 mm
    cy = m * cx + b
    x = cx + 0.5 * w * c - ln * s
    y = cy + 0.5 * w * s + ln * c
    assert clearance(x, y, c, s, known) == pytest.approx(0.0, abs=1e-15)
    k = math.sqrt(1 + m * m)
    assert clearance(x, y + 0.01, c, s, known) == pytest.approx(0.01 / k, rel=1e-12)
    assert clearance(x, y - 0.003, c, s, known) == pytest.approx(-0.003 / k, rel=1e-12)
    assert clearance(x, y, c, s, {"peg_width": w}) is None


def test_bound_forms_give_the_same_bits() -> None:
    """row_at / commit_at / residual_at (q bound once, the segmenter's hot path) are the
    same arithmetic as row, dtau and residual: bit-identical on random poses and q."""
    rng = np.random.default_rng(7)
    for model in MODELS.values():
        for _ in range(300):
            x, y = rng.uniform(-0.2, 0.2, size=2).tolist()
            th = float(rng.uniform(-0.6, 0.6))
            c, s = math.cos(th), math.sin(th)
            qr = tuple(rng.uniform(-0.05, 0.05, size=len(model.residual_needs)).tolist())
            assert model.residual_at is not None
            assert model.residual_at(qr)(x, y, c, s, th) == model.residual(x, y, c, s, th, qr)
            if model.row is None:
                continue
            assert model.row_at is not None and model.commit_at is not None
            assert model.dtau is not None
            q = tuple(rng.uniform(-0.05, 0.05, size=len(model.needs)).tolist())
            phi, tau = model.row(x, y, c, s, th, q)
            assert model.row_at(q)(x, y, c, s, th) == (*phi, tau)
            full = (*phi, tau, *model.dtau(x, y, c, s, th, q))
            assert model.commit_at(q)(x, y, c, s, th) == full

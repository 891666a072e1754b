"""Contact pairs and their docs/model.md names at the poses of each subtask (exact geometry)."""

from __future__ import annotations

import math

import pytest

from propid.core.model.properties import REFERENCE_GEOMETRY as G
from propid.core.model.properties import Geometry
from propid.core.sim.contact import (
    BIT_A,
    BIT_B,
    BIT_BOTTOM,
    BIT_SIDE,
    BIT_TABLE,
    ContactConfig,
    ContactModel,
)
from propid.core.sim.plan import seat_angle, tip_for, wall_depth

HW, LEN, DEP = 0.5 * G.peg_width, G.peg_length, G.hole_depth
D = 2e-6  # a small penetration
SLOPED = Geometry(
    table_slope=0.04,
    hole_corner_y=-0.080 + 0.04 * 0.053,
    hole_right_wall=0.053 + 0.04 * (-0.080 + 0.04 * 0.053) + 0.027 * (1 + 0.04**2) ** 0.5,
)


def _mask(model: ContactModel, tu: float, tv: float, psi: float) -> tuple[float, ...]:
    x, y = model.frame.to_world(tu, tv)
    return model.wrench(x, y, psi + model.frame.phi, 0.0, 0.0, 0.0)


@pytest.fixture(params=[G, SLOPED], ids=["level", "sloped"])
def model(request: pytest.FixtureRequest) -> ContactModel:
    m = ContactModel(request.param)
    assert m.frame.width == pytest.approx(G.hole_width, abs=1e-6)  # same hole, tilted table
    return m


def test_free_peg_has_no_contact(model: ContactModel) -> None:
    assert _mask(model, -0.03, 0.08, 0.3) == (0.0, 0.0, 0.0, 0)


def test_corner_on_table_force_is_k_times_penetration(model: ContactModel) -> None:
    psi = math.radians(25)
    tu, tv = tip_for(-0.02, -D, psi, -HW, -LEN)
    fx, fy, tq, mask = _mask(model, tu, tv, psi)
    assert mask == BIT_TABLE
    k = model.config.stiffness
    c, s = model.frame.c, model.frame.s
    assert (fx, fy) == pytest.approx((-s * k * D, c * k * D), rel=1e-6)
    # torque about the tip of a normal force at c_left: r_u * F_v (table frame)
    ru = -HW * math.cos(psi) + LEN * math.sin(psi)
    assert tq == pytest.approx(ru * k * D, rel=1e-5)


def test_hole_corner_on_peg_side(model: ContactModel) -> None:
    psi = math.radians(35)
    tu, tv = tip_for(0.0, 0.0, psi, -HW + D, 0.005 - LEN)
    assert _mask(model, tu, tv, psi)[3] == BIT_A


def test_two_contact_insertion(model: ContactModel) -> None:
    psi = math.radians(40)
    tu, tv = tip_for(0.0, 0.0, psi, -HW + D, wall_depth(G, psi) + 2 * D - LEN)
    assert _mask(model, tu, tv, psi)[3] == BIT_A | BIT_B


def test_seated(model: ContactModel) -> None:
    psi = math.radians(20)
    tu, tv = tip_for(G.hole_width - G.peg_width * math.cos(psi) + D, -DEP - D, psi, -HW, -LEN)
    assert _mask(model, tu, tv, psi)[3] == BIT_B | BIT_BOTTOM


def test_flush_with_the_right_wall(model: ContactModel) -> None:
    tu, tv = tip_for(G.hole_width - G.peg_width + D, -DEP - D, 0.0, -HW, -LEN)
    assert _mask(model, tu, tv, 0.0)[3] == BIT_SIDE | BIT_BOTTOM


def test_seat_angle_is_where_two_contacts_reach_the_bottom() -> None:
    psi = seat_angle(G)
    assert wall_depth(G, psi) * math.cos(psi) == pytest.approx(DEP, abs=1e-12)
    assert 30 < math.degrees(psi) < 36


@pytest.mark.parametrize("bad", [{"stiffness": 0.0}, {"friction": -0.1}, {"damping": math.inf}])
def test_bad_contact_config(bad: dict[str, float]) -> None:
    from propid.core.errors import ConfigError

    with pytest.raises(ConfigError):
        ContactConfig(**bad)

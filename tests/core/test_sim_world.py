"""Remote arm physics: rest, energy in free motion, penetration bound, compliance, encoders."""

from __future__ import annotations

import math

import pytest

from propid.core.control.law import BilateralPD
from propid.core.model.properties import REFERENCE_GEOMETRY as G
from propid.core.sim.contact import TableFrame
from propid.core.sim.master import HandConfig, SimMaster
from propid.core.sim.plan import tip_for
from propid.core.sim.world import ArmConfig, RemoteArm, quantise

FRAME = TableFrame(G)


def _tip_with_corner_at(cu: float, cv: float, psi: float) -> tuple[float, float]:
    """World tip position putting c_left at table-frame (cu, cv)."""
    tu, tv = tip_for(cu, cv, psi, -0.5 * G.peg_width, -G.peg_length)
    return FRAME.to_world(tu, tv)


def test_free_body_at_rest_stays_at_rest() -> None:
    arm = RemoteArm(G)
    arm.reset(0.0, 0.0, 0.3)
    before = (arm.x, arm.y, arm.th, arm.read())
    for _ in range(20_000):
        arm.advance()
    assert (arm.x, arm.y, arm.th, arm.read()) == before
    assert arm.energy() == 0.0


def test_peg_resting_on_the_table_stays_at_rest() -> None:
    x, y = _tip_with_corner_at(-0.02, 0.0, math.radians(25))
    arm = RemoteArm(G)
    arm.reset(x, y, math.radians(25))
    for _ in range(20_000):
        arm.advance()
    assert (arm.x, arm.y, arm.th) == (x, y, math.radians(25))


def test_coupled_devices_at_rest_stay_at_rest() -> None:
    x, y, th = 0.02, 0.0, 0.4  # peg clear of the table
    arm, master, pd = RemoteArm(G), SimMaster(), BilateralPD()
    arm.reset(x, y, th)
    master.reset(x, y, th)
    for _ in range(10_000):
        f = pd.update(master.read(), arm.read())
        master.command(*BilateralPD.master_of(f))
        arm.command(*f)
        master.advance(x, y, th)
        arm.advance()
    assert (arm.x, arm.y, arm.th, master.x, master.y, master.th) == (x, y, th, x, y, th)
    assert pd.last == (0.0, 0.0, 0.0)


def test_energy_constant_without_forces() -> None:
    cfg = ArmConfig(damping=0.0, angular_damping=0.0)
    arm = RemoteArm(G, cfg)
    arm.reset(0.0, 0.2, 0.0)  # far above the table
    arm.vx, arm.vy, arm.om = 0.01, -0.003, 0.5
    e0 = arm.energy()
    for _ in range(10_000):
        arm.advance()
        assert arm.energy() == pytest.approx(e0, rel=1e-12)


def test_energy_does_not_grow_in_coupled_free_motion() -> None:
    """Master and remote released with a 5 mm, 0.1 rad offset, no hand, no device damping:
    the eq. (8) coupling (spring + damper on encoder readings) never gains energy."""
    cfg = ArmConfig(damping=0.0, angular_damping=0.0)
    arm = RemoteArm(G, cfg)
    master = SimMaster(cfg, HandConfig(0.0, 0.0, 0.0, 0.0))
    pd = BilateralPD()
    g = pd.gains
    arm.reset(0.0, 0.2, 0.0)
    master.reset(0.005, 0.2, 0.1)

    def energy() -> float:
        spring = 0.5 * g.kp_x * (master.x - arm.x) ** 2 + 0.5 * g.kp_y * (master.y - arm.y) ** 2
        spring += 0.5 * g.kp_theta * (master.th - arm.th) ** 2
        return arm.energy() + master.energy() + spring

    e0 = energy()
    peak = e0
    for _ in range(20_000):
        f = pd.update(master.read(), arm.read())
        master.command(*BilateralPD.master_of(f))
        arm.command(*f)
        master.advance(0.0, 0.0, 0.0)
        arm.advance()
        peak = max(peak, energy())
    assert peak <= e0 * 1.01  # quantised readings: at most encoder-count sized wiggles
    assert energy() < 0.05 * e0  # and the damping term removes it


@pytest.mark.parametrize("psi_deg", [0.0, 25.0])
def test_penetration_under_2n_is_below_50um(psi_deg: float) -> None:
    psi = math.radians(psi_deg)
    x, y = _tip_with_corner_at(-0.02, 0.0, psi)
    arm = RemoteArm(G)
    arm.reset(x, y, psi)
    for _ in range(5_000):  # 0.5 s: push down with 2 N, hold the angle with a stiff PD
        arm.command(0.0, -2.0, -5.0 * (arm.th - psi) - 0.02 * arm.om)
        arm.advance()
    pen = -FRAME.to_table(*_corner_world(arm, -1))[1]
    if psi_deg == 0.0:
        pen = max(pen, -FRAME.to_table(*_corner_world(arm, +1))[1])
    assert 0.0 < pen < 5e-5
    assert arm.f_contact[1] == pytest.approx(2.0, rel=1e-3)
    assert arm.contacts.max_penetration < 5e-5


def _corner_world(arm: RemoteArm, side: int) -> tuple[float, float]:
    c, s = math.cos(arm.th), math.sin(arm.th)
    xt, yt = side * 0.5 * G.peg_width, -G.peg_length
    return arm.x + xt * c - yt * s, arm.y + xt * s + yt * c


def test_measured_tip_lags_under_load_and_is_quantised() -> None:
    x, y = _tip_with_corner_at(-0.02, 0.0, 0.0)
    cfg = ArmConfig()
    arm = RemoteArm(G, cfg)
    arm.reset(x, y, 0.0)
    for _ in range(5_000):
        arm.command(0.0, -1.0, -5.0 * arm.th - 0.02 * arm.om)
        arm.advance()
    mx, my, mth = arm.read()[:3]
    # deflection F/k = 1 N / 5 N/mm = 0.2 mm below the true tip, to within one count
    assert my - (arm.y - 1.0 / cfg.stiffness) == pytest.approx(0.0, abs=cfg.position_resolution)
    assert my == quantise(my, cfg.position_resolution)
    assert mx == quantise(mx, cfg.position_resolution)
    assert mth == quantise(mth, cfg.angle_resolution)


def test_release_unloads_the_arm() -> None:
    x, y = _tip_with_corner_at(-0.02, -1e-5, 0.0)
    arm = RemoteArm(G)
    arm.reset(x, y, 0.0)
    arm.advance()
    assert arm.mask != 0 and arm.f_contact[1] > 0
    arm.release()
    arm.advance()
    assert arm.mask == 0 and arm.f_contact == (0.0, 0.0, 0.0)

"""Bilateral PD law (paper eq. 8): exact values, symmetry, config checks."""

from __future__ import annotations

import pytest

from propid.core.control.devices import Device
from propid.core.control.law import BilateralPD, ControlGains, pd_force
from propid.core.errors import ConfigError
from propid.core.model.properties import REFERENCE_GEOMETRY
from propid.core.sim.master import SimMaster
from propid.core.sim.world import RemoteArm


def test_pd_force_is_eq8() -> None:
    assert pd_force(400.0, 2.0, 0.010, 0.5, 0.004, 0.25) == pytest.approx(
        400.0 * 0.006 + 2.0 * 0.25, abs=1e-15
    )


def test_update_per_axis_and_master_is_negated() -> None:
    g = ControlGains(kp_x=100.0, kp_y=200.0, kp_theta=3.0, kv_x=1.0, kv_y=2.0, kv_theta=0.5)
    pd = BilateralPD(g)
    master = (0.01, 0.02, 0.3, 0.1, 0.2, 1.0)
    remote = (0.0, 0.03, 0.1, 0.0, -0.2, 0.5)
    f = pd.update(master, remote)
    assert f == pytest.approx((100 * 0.01 + 0.1, 200 * -0.01 + 2 * 0.4, 3 * 0.2 + 0.5 * 0.5))
    assert BilateralPD.master_of(f) == (-f[0], -f[1], -f[2])
    assert pd.last == f


def test_equal_states_give_zero_force() -> None:
    s = (0.05, -0.02, 0.4, 0.01, 0.0, -0.1)
    assert BilateralPD().update(s, s) == (0.0, 0.0, 0.0)


def test_master_below_remote_pushes_down() -> None:
    """The sign contract: negative fy means the remote is pushed down (docs/model.md)."""
    f = BilateralPD().update((0.0, -0.003, 0.0, 0, 0, 0), (0.0, 0.0, 0.0, 0, 0, 0))
    assert f[1] < -0.2


@pytest.mark.parametrize("key", ["kp_x", "kv_theta"])
@pytest.mark.parametrize("bad", [-1.0, float("nan"), "1"])
def test_bad_gains_raise_config_error(key: str, bad: object) -> None:
    with pytest.raises(ConfigError) as e:
        ControlGains(**{key: bad})  # type: ignore[arg-type]
    assert e.value.key == f"gains.{key}"


def test_sim_devices_implement_the_interface() -> None:
    assert isinstance(SimMaster(), Device)
    assert isinstance(RemoteArm(REFERENCE_GEOMETRY), Device)

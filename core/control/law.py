"""Symmetric bilateral PD control law between master and remote (paper eq. 8, docs/model.md).

Per axis i ∈ {x, y, θ}::

    F_remote_i = Kp_i (X_master_i − X_remote_i) + Kv_i (Ẋ_master_i − Ẋ_remote_i)
    F_master_i = −F_remote_i

The remote controller output ``F_remote`` is the contact-force estimate published in the raw
stream (``fx``, ``fy``, ``torque``): negative ``fy`` means the remote tip is pushed down onto
the environment.  Forces in N, torque in N·m, positions in m and rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from propid.core.errors import ConfigError

#: A device state as read from a device: (x, y, theta, vx, vy, omega), SI units.
State = tuple[float, float, float, float, float, float]
#: A generalised force (fx, fy, torque) in N, N, N·m.
Wrench = tuple[float, float, float]


@dataclass(frozen=True)
class ControlGains:
    """PD gains of eq. (8) per axis: Kp in N/m (N·m/rad for θ), Kv in N·s/m (N·m·s/rad).

    Defaults are PHANToM-class (soft position coupling of 0.4 N/mm)."""

    kp_x: float = 400.0
    kp_y: float = 400.0
    kp_theta: float = 1.5
    kv_x: float = 2.0
    kv_y: float = 2.0
    kv_theta: float = 0.01

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"gains.{f.name}", "a finite number >= 0", v)


def pd_force(kp: float, kv: float, x_m: float, v_m: float, x_r: float, v_r: float) -> float:
    """One axis of eq. (8): the force the controller applies to the remote."""
    return kp * (x_m - x_r) + kv * (v_m - v_r)


class BilateralPD:
    """The eq. (8) law for the three planar axes; stateless apart from the last output."""

    def __init__(self, gains: ControlGains | None = None) -> None:
        self.gains = gains if gains is not None else ControlGains()
        g = self.gains
        self._k = (g.kp_x, g.kp_y, g.kp_theta, g.kv_x, g.kv_y, g.kv_theta)
        self.last: Wrench = (0.0, 0.0, 0.0)

    def reset(self) -> None:
        self.last = (0.0, 0.0, 0.0)

    def update(self, master: State, remote: State) -> Wrench:
        """F_remote from the two device states; F_master is its negation (see ``master_of``)."""
        kpx, kpy, kpt, kvx, kvy, kvt = self._k
        out = (
            kpx * (master[0] - remote[0]) + kvx * (master[3] - remote[3]),
            kpy * (master[1] - remote[1]) + kvy * (master[4] - remote[4]),
            kpt * (master[2] - remote[2]) + kvt * (master[5] - remote[5]),
        )
        self.last = out
        return out

    @staticmethod
    def master_of(remote_wrench: Wrench) -> Wrench:
        """F_master = −F_remote (eq. 8)."""
        return (-remote_wrench[0], -remote_wrench[1], -remote_wrench[2])

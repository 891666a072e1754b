"""The simulated master device held by the operator's hand.

A planar rigid body (same device class as the remote) pulled by the hand impedance towards
the operator's hand target and pushed by the controller's F_master = −F_remote (eq. 8);
symplectic Euler at the control period; quantised encoders like the remote's. Implements
:class:`propid.core.devices.Device`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from propid.core.errors import ConfigError
from propid.core.sim.world import DT, ArmConfig, _Encoder


@dataclass(frozen=True)
class HandConfig:
    """Hand impedance holding the stylus: N/m, N·s/m, N·m/rad, N·m·s/rad."""

    stiffness: float = 800.0
    damping: float = 8.0
    angular_stiffness: float = 3.0
    angular_damping: float = 0.03

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"hand.{f.name}", "a finite number >= 0", v)


class SimMaster:
    """Master device + hand; ``advance(hx, hy, hθ)`` integrates one period."""

    def __init__(
        self, arm: ArmConfig | None = None, hand: HandConfig | None = None, dt: float = DT
    ) -> None:
        self.config = arm if arm is not None else ArmConfig()
        self.hand = hand if hand is not None else HandConfig()
        self.dt = dt
        self.encoder = _Encoder(self.config, dt)
        self.reset(0.0, 0.0, 0.0)

    def reset(self, x: float, y: float, th: float) -> None:
        self.x, self.y, self.th = x, y, th
        self.vx = self.vy = self.om = 0.0
        self.cmd = (0.0, 0.0, 0.0)
        self.encoder.reset(x, y, th)

    def read(self) -> tuple[float, float, float, float, float, float]:
        return self.encoder.read()

    def command(self, fx: float, fy: float, torque: float) -> None:
        self.cmd = (fx, fy, torque)

    def advance(self, hx: float, hy: float, hth: float) -> None:
        c = self.config
        h = self.hand
        dt = self.dt
        fx, fy, tq = self.cmd
        bx = c.damping + h.damping
        bt = c.angular_damping + h.angular_damping
        self.vx += (fx + h.stiffness * (hx - self.x) - bx * self.vx) / c.mass * dt
        self.vy += (fy + h.stiffness * (hy - self.y) - bx * self.vy) / c.mass * dt
        self.om += (tq + h.angular_stiffness * (hth - self.th) - bt * self.om) / c.inertia * dt
        self.x += self.vx * dt
        self.y += self.vy * dt
        self.th += self.om * dt
        self.encoder.sample(self.x, self.y, self.th)

    def energy(self) -> float:
        c = self.config
        return 0.5 * c.mass * (self.vx**2 + self.vy**2) + 0.5 * c.inertia * self.om**2

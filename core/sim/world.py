"""The simulated remote arm holding the peg, in contact with the table and hole.

The arm is a planar rigid body at the tip (gripper point) with mass, rotational inertia and
viscous damping, driven by the controller's command and the contact wrench
(:mod:`propid.core.sim.contact`), integrated semi-implicitly (symplectic Euler) at the control
period. Its encoders sit on the motor side of a compliant arm: the measured pose is the true
tip pose minus the deflection ``F_contact / k_arm`` (and ``τ_contact / k_arm_θ``), quantised to
the encoder resolution; measured velocities are low-pass filtered encoder differences, as on a
PHANToM. It implements :class:`propid.core.devices.Device`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

from propid.core.errors import ConfigError
from propid.core.model.properties import Geometry
from propid.core.sim.contact import ContactConfig, ContactModel

DT = 1.0e-4  # s, the 10 kHz control period


@dataclass(frozen=True)
class ArmConfig:
    """Remote (and master) device parameters, SI: kg, kg·m², N·s/m, N·m·s/rad, N/m,
    N·m/rad, m, rad, Hz."""

    mass: float = 0.08
    inertia: float = 1.5e-4
    damping: float = 0.5
    angular_damping: float = 1.0e-3
    stiffness: float = 5000.0  # arm compliance: PHANToM-class, a few N/mm
    angular_stiffness: float = 20.0
    position_resolution: float = 3.0e-5  # 0.03 mm encoder counts
    angle_resolution: float = math.radians(0.05)
    velocity_cutoff_hz: float = 150.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"arm.{f.name}", "a finite number >= 0", v)
        for key in ("mass", "inertia", "stiffness", "angular_stiffness", "velocity_cutoff_hz"):
            if getattr(self, key) <= 0:
                raise ConfigError(f"arm.{key}", "a number > 0", getattr(self, key))
        if self.position_resolution <= 0 or self.angle_resolution <= 0:
            raise ConfigError("arm", "encoder resolutions > 0", self)


def quantise(value: float, step: float) -> float:
    """Round to the nearest encoder count."""
    return math.floor(value / step + 0.5) * step


class _Encoder:
    """Quantised pose and filtered-difference velocity of one device."""

    def __init__(self, cfg: ArmConfig, dt: float) -> None:
        self._qp = cfg.position_resolution
        self._qa = cfg.angle_resolution
        self._a = 1.0 - math.exp(-2.0 * math.pi * cfg.velocity_cutoff_hz * dt)
        self._inv_dt = 1.0 / dt
        self.reset(0.0, 0.0, 0.0)

    def reset(self, x: float, y: float, th: float) -> None:
        self.x = quantise(x, self._qp)
        self.y = quantise(y, self._qp)
        self.th = quantise(th, self._qa)
        self.vx = self.vy = self.om = 0.0

    def sample(self, x: float, y: float, th: float) -> None:
        qx = math.floor(x / self._qp + 0.5) * self._qp
        qy = math.floor(y / self._qp + 0.5) * self._qp
        qt = math.floor(th / self._qa + 0.5) * self._qa
        a = self._a
        k = self._inv_dt
        self.vx += a * ((qx - self.x) * k - self.vx)
        self.vy += a * ((qy - self.y) * k - self.vy)
        self.om += a * ((qt - self.th) * k - self.om)
        self.x, self.y, self.th = qx, qy, qt

    def read(self) -> tuple[float, float, float, float, float, float]:
        return (self.x, self.y, self.th, self.vx, self.vy, self.om)


class RemoteArm:
    """Remote manipulator + peg + environment; a :class:`~propid.core.devices.Device`."""

    def __init__(
        self,
        geometry: Geometry,
        arm: ArmConfig | None = None,
        contact: ContactConfig | None = None,
        dt: float = DT,
    ) -> None:
        self.config = arm if arm is not None else ArmConfig()
        self.geometry = geometry
        self.contacts = ContactModel(geometry, contact)
        self.dt = dt
        self.encoder = _Encoder(self.config, dt)
        c = self.config
        self._im = 1.0 / c.mass
        self._ii = 1.0 / c.inertia
        self._ck = 1.0 / c.stiffness
        self._ckt = 1.0 / c.angular_stiffness
        self.reset(0.0, 0.0, 0.0)

    def reset(self, x: float, y: float, th: float) -> None:
        """Place the tip at rest at (x, y, θ), holding the peg, with no command."""
        self.x, self.y, self.th = x, y, th
        self.vx = self.vy = self.om = 0.0
        self.cmd = (0.0, 0.0, 0.0)
        self.f_contact = (0.0, 0.0, 0.0)
        self.mask = 0
        self.released = False
        self.contacts.max_penetration = 0.0
        self.encoder.reset(x, y, th)

    def read(self) -> tuple[float, float, float, float, float, float]:
        return self.encoder.read()

    def command(self, fx: float, fy: float, torque: float) -> None:
        self.cmd = (fx, fy, torque)

    def release(self) -> None:
        """Open the gripper: the peg stays where it is and no longer loads the arm."""
        self.released = True

    def advance(self) -> None:
        """Integrate one control period (symplectic Euler), then sample the encoders."""
        if self.released:
            cx = cy = ct = 0.0
            mask = 0
        else:
            cx, cy, ct, mask = self.contacts.wrench(
                self.x, self.y, self.th, self.vx, self.vy, self.om
            )
        fx, fy, tq = self.cmd
        c = self.config
        dt = self.dt
        self.vx += (fx + cx - c.damping * self.vx) * self._im * dt
        self.vy += (fy + cy - c.damping * self.vy) * self._im * dt
        self.om += (tq + ct - c.angular_damping * self.om) * self._ii * dt
        self.x += self.vx * dt
        self.y += self.vy * dt
        self.th += self.om * dt
        self.f_contact = (cx, cy, ct)
        self.mask = mask
        # measured on the motor side of the compliant arm: it lags the tip under load
        self.encoder.sample(
            self.x - cx * self._ck, self.y - cy * self._ck, self.th - ct * self._ckt
        )

    def energy(self) -> float:
        """Kinetic energy of the arm (J)."""
        c = self.config
        return 0.5 * c.mass * (self.vx**2 + self.vy**2) + 0.5 * c.inertia * self.om**2


def sim_arm_compliance(trial_config: Any = None) -> tuple[float, float]:
    """(m/N, rad/(N·m)) = (1/stiffness, 1/angular_stiffness) of the simulated remote arm
    (:class:`ArmConfig`) of a ``TrialConfig`` (its ``arm``), an ``ArmConfig``,
    or None (the default arm): what a calibrated rig would set in RefineConfig."""
    arm = getattr(trial_config, "arm", trial_config)
    if arm is None:
        arm = ArmConfig()
    if not isinstance(arm, ArmConfig):
        raise TypeError(f"sim_arm_compliance: expected a TrialConfig or ArmConfig, got {arm!r}")
    return 1.0 / arm.stiffness, 1.0 / arm.angular_stiffness

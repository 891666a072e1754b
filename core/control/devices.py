"""The device interface the bilateral controller talks to (master and remote alike).

A device reports its measured pose and velocity and accepts a commanded generalised force::

    state = device.read()            # (x, y, theta, vx, vy, omega): m, rad, m/s, rad/s
    device.command(fx, fy, torque)   # N, N, N·m, held until the next command

The simulated master (``propid.core.sim.master.SimMaster``) and remote arm
(``propid.core.sim.world.RemoteArm``) implement it; they also have ``advance()`` which
integrates one control period, because simulated time only moves when it is stepped.

How a real backend plugs in: write a class (in ``services/`` or a separate package, never in
``core/``, since it needs the vendor SDK and a clock) with ``read()`` returning the forward
kinematics of the encoders projected onto the task plane (world frame W of docs/model.md, tip =
gripper point, θ counter-clockwise) and ``command()`` mapping the planar wrench to joint
torques through the Jacobian transpose and saturating at the device limit. Velocities are
whatever the device provides (filtered encoder differences on a PHANToM). Its ``advance()`` is
a no-op: the wall clock advances a real device. The controller service then runs the same
read → :class:`propid.core.control.BilateralPD` → command cycle at 10 kHz under
``propid.services.pacing``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable


@runtime_checkable
class Device(Protocol):
    """A planar haptic device: read its state, command its force."""

    def read(self) -> tuple[float, float, float, float, float, float]:
        """Measured (x, y, theta, vx, vy, omega), SI units, world frame."""
        ...

    def command(self, fx: float, fy: float, torque: float) -> None:
        """Commanded force (N) and torque (N·m) at the tip, world frame."""
        ...

"""The 50 Hz sample the segmenter consumes (docs/design.md, 'teleop/sample')."""

from __future__ import annotations

import math
from dataclasses import dataclass

#: Float fields of a sample, in order: tip position (m), angle (rad), velocities
#: (m/s, rad/s) and the force estimate, i.e. the remote controller output of paper
#: eq. (8) (N, N·m).  Negative ``fy`` means the tip pushes down on the environment.
FLOAT_FIELDS: tuple[str, ...] = ("x", "y", "theta", "vx", "vy", "omega", "fx", "fy", "torque")


@dataclass(frozen=True, slots=True)
class Sample:
    """One 50 Hz sample of the remote tip (world frame W of docs/model.md, SI units).

    ``stamp_ns`` is source (controller) time in integer nanoseconds; ``switch`` is
    the operator's segmentation switch (pressed = True).
    """

    stamp_ns: int
    x: float
    y: float
    theta: float
    vx: float = 0.0
    vy: float = 0.0
    omega: float = 0.0
    fx: float = 0.0
    fy: float = 0.0
    torque: float = 0.0
    switch: bool = False

    def is_finite(self) -> bool:
        """True when every float field is finite."""
        return all(math.isfinite(getattr(self, f)) for f in FLOAT_FIELDS)

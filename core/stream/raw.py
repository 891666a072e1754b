"""10 kHz raw blocks and ground-truth blocks (docs/design.md, 'teleop/raw' and 'sim/truth').

A block carries ``n`` consecutive controller steps as columns of equal length; sample ``i``
is at ``stamp_ns + i * period_ns`` (controller time, integer ns).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from propid.core.model.properties import Contact, Geometry

#: Float columns of a raw block: master and measured remote tip pose (m, rad), the measured
#: remote velocities (m/s, rad/s) and the remote controller output of paper eq. (8), which is
#: the contact-force estimate (N, N·m; F_master = −F_remote).
RAW_FIELDS: tuple[str, ...] = (
    "master_x",
    "master_y",
    "master_theta",
    "remote_x",
    "remote_y",
    "remote_theta",
    "remote_vx",
    "remote_vy",
    "remote_omega",
    "fx",
    "fy",
    "torque",
)

#: Bit of each primary contact in a truth block's ``contacts`` mask.
CONTACT_BITS: dict[Contact, int] = {c: 1 << i for i, c in enumerate(Contact)}

CONTROL_PERIOD_NS = 100_000  # 10 kHz


@dataclass
class RawBlock:
    """``n`` controller steps: ``columns[name]`` is a float64 array for each of RAW_FIELDS,
    ``switch`` a bool array (operator's segmentation switch, pressed = True)."""

    stamp_ns: int
    seq: int
    columns: dict[str, np.ndarray]
    switch: np.ndarray
    period_ns: int = CONTROL_PERIOD_NS

    @property
    def n(self) -> int:
        return int(self.switch.shape[0])

    def stamps_ns(self) -> np.ndarray:
        """Integer ns stamp of every step in the block."""
        return self.stamp_ns + self.period_ns * np.arange(self.n, dtype=np.int64)


@dataclass
class TruthBlock:
    """Ground truth for the same steps as the raw block of equal ``stamp_ns``:
    ``subtask`` (1..7, docs/model.md task table) and ``contacts`` (bit mask, CONTACT_BITS) per
    step, and the true geometry of the trial."""

    stamp_ns: int
    seq: int
    subtask: np.ndarray
    contacts: np.ndarray
    geometry: Geometry = field(default_factory=Geometry)
    period_ns: int = CONTROL_PERIOD_NS

    @property
    def n(self) -> int:
        return int(self.subtask.shape[0])

"""The contact gate: windows are tested only while contact force is present (paper §IV-C).

The vertical force estimate is low-pass filtered (core/ident/acceptance.py ForceGate); the
gate is on while the filtered force is below ``force_threshold`` (−0.2 N: the tip pushes
down). The segmenter reads how long it has been on (a window must be in contact before it is
tested) or off (a lift-off).
"""

from __future__ import annotations

from propid.core.ident.acceptance import ForceGate
from propid.core.ident.config import SegmenterConfig


class ContactGate:
    """The filtered force gate and the lengths of its current on and off runs (samples)."""

    def __init__(self, config: SegmenterConfig) -> None:
        self._filter = ForceGate(
            config.force_cutoff_hz, config.sample_period_s, config.force_threshold
        )
        self.on_run = 0
        self.off_run = 0

    @property
    def force(self) -> float:
        """The filtered vertical force (N)."""
        return self._filter.value

    def update(self, fy: float) -> None:
        """One sample's raw vertical force (N)."""
        if self._filter.update(fy):
            self.on_run += 1
            self.off_run = 0
        else:
            self.on_run = 0
            self.off_run += 1

"""One-sample outliers: a pose off its track for one sample, held a sample and dropped.

An encoder glitch puts one sample's position millimetres off (issue 9's evaluation has
0.3 % of them, 2 mm std). Every window holding it then fails its test — a 2 mm residual
against the 0.5 mm tolerance, an R² one such point breaks — so a 1 s subtask can be
missed for a whole window, and a window that still passes commits it. A real motion does
not leave its track and come back within one 20 ms sample while the peg is pressed on the
parts: where the track bends hardest on clean data (the peg dropping into the hole, a
lift-off) it leaves its track and does not come back. On clean simulated and kinematic
trials the statistic below stays under 0.26 mm and 0.5° in contact (docs/segmenter.md).

``SpikeFilter.update(item, x, y, θ, fy, stamp)`` holds a sample that, in contact (the raw
vertical force below the gate's threshold), lies more than ``threshold`` (position, m) or
``angle_threshold`` (rad) off the track extrapolated from the two released samples before
it, and decides at the next sample. The held sample is an outlier when the next one is in
contact too, back on the old track (within half the excursion of the held one) and the
held one lies more than the threshold off the chord of its neighbours: it is dropped.
Otherwise it is released with the new one, one sample late. Extrapolation and chord are
by the stamps, so a gap (a bad sample skipped) bends nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Generic, TypeVar

Item = TypeVar("Item")

#: The released samples' (x, y, θ, stamp) kept for the track: the last two.
_Point = tuple[float, float, float, int]


@dataclass(frozen=True)
class _Held(Generic[Item]):
    item: Item
    point: _Point
    contact: bool


class SpikeFilter(Generic[Item]):
    """Holds a sample off its track for one sample and drops it when it was an outlier.

    Parameters
    ----------
    threshold
        Position excursion (m) that makes a sample suspect, and an outlier when it came
        back.
    angle_threshold
        The same for the angle θ (rad).
    force_threshold
        The contact gate's threshold (N): only samples in contact are checked.
    """

    def __init__(self, threshold: float, angle_threshold: float, force_threshold: float) -> None:
        self.threshold = threshold
        self.angle_threshold = angle_threshold
        self.force_threshold = force_threshold
        self.reset()

    def reset(self) -> None:
        """Forget the track, the held sample and the count."""
        self._a: _Point | None = None  # the last two released samples' points, older first
        self._b: _Point | None = None
        self._track_contact = False  # the last released sample was in contact
        self._held: _Held[Item] | None = None
        #: Samples dropped as outliers since reset.
        self.dropped = 0

    @property
    def holding(self) -> bool:
        """A sample waits for the next one."""
        return self._held is not None

    def passes(self, x: float, y: float, theta: float, fy: float, stamp: int) -> bool:
        """Nothing is held and this sample is not suspect: it joins the track and the
        caller processes it (the common case, kept cheap); False: call :meth:`update`."""
        if self._held is not None:
            return False
        point = (x, y, theta, stamp)
        contact = fy < self.force_threshold
        if self._suspect(point, contact):
            return False
        self._a, self._b = self._b, point
        self._track_contact = contact
        return True

    def update(
        self, item: Item, x: float, y: float, theta: float, fy: float, stamp: int
    ) -> tuple[list[Item], bool]:
        """One admitted sample that did not pass (:meth:`passes`), or any sample: (the
        samples released now, oldest first; whether a held sample was dropped as an
        outlier)."""
        point = (x, y, theta, stamp)
        contact = fy < self.force_threshold
        out: list[Item] = []
        dropped = False
        held = self._held
        if held is not None:
            self._held = None
            if contact and held.contact and self._came_back(held.point, point):
                self.dropped += 1
                dropped = True
            else:
                self._release(held.item, held.point, held.contact, out)
        if self._suspect(point, contact):
            if dropped:  # the sample after an outlier is back on the track by construction
                self._release(item, point, contact, out)
            else:
                self._held = _Held(item, point, contact)
        else:
            self._release(item, point, contact, out)
        return out, dropped

    def flush(self) -> list[Item]:
        """The held sample, if any (the stream ended: nothing to decide it by)."""
        held, self._held = self._held, None
        if held is None:
            return []
        out: list[Item] = []
        self._release(held.item, held.point, held.contact, out)
        return out

    def _release(self, item: Item, point: _Point, contact: bool, out: list[Item]) -> None:
        out.append(item)
        self._a, self._b = self._b, point
        self._track_contact = contact

    def _suspect(self, p: _Point, contact: bool) -> bool:
        """``p`` is to be held: in contact after a released sample in contact, and off
        the track."""
        return contact and self._track_contact and self._off_track(p)

    def _off_track(self, p: _Point) -> bool:
        """``p`` is beyond a threshold from the track extrapolated to its stamp."""
        a, b = self._a, self._b
        if a is None or b is None:
            return False
        e = _extrapolate(a, b, p[3])
        return math.hypot(p[0] - e[0], p[1] - e[1]) > self.threshold or (
            abs(p[2] - e[2]) > self.angle_threshold
        )

    def _came_back(self, held: _Point, nxt: _Point) -> bool:
        """``held`` was a one-sample excursion: ``nxt`` is on the track extrapolated past it
        (within half the excursion) and ``held`` is off the chord from the last released
        sample to ``nxt`` by more than a threshold — in position or in angle."""
        a, b = self._a, self._b
        if a is None or b is None:
            return False
        back = _extrapolate(a, b, nxt[3])
        chord = _extrapolate(b, nxt, held[3])
        off = math.hypot(held[0] - chord[0], held[1] - chord[1])
        miss = math.hypot(nxt[0] - back[0], nxt[1] - back[1])
        if off > self.threshold and miss <= 0.5 * off:
            return True
        off_a, miss_a = abs(held[2] - chord[2]), abs(nxt[2] - back[2])
        return off_a > self.angle_threshold and miss_a <= 0.5 * off_a


def _extrapolate(a: _Point, b: _Point, stamp: int) -> tuple[float, float, float]:
    """The line through ``a`` and ``b`` (by their stamps) at ``stamp``."""
    span = b[3] - a[3]
    u = (stamp - b[3]) / span if span > 0 else 0.0
    return (b[0] + u * (b[0] - a[0]), b[1] + u * (b[1] - a[1]), b[2] + u * (b[2] - a[2]))

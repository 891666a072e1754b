"""Sample admission: a 50 Hz Sample checked, counted when bad, and corrected for the arm.

A sample is bad when a field is missing, non-numeric, non-finite or out of range, or its stamp
is not an integer or not later than the last good one; the reason is counted and the sample
skipped (``admit`` never raises on data). A good sample's pose is corrected for the remote
arm's compliance when it is known (docs/model.md, "Sensing"): the encoders sit on the motor
side, so the tip is at X − c·fx, Y − c·fy, θ − c_θ·τ with c = 1/k (m/N), c_θ = 1/k_θ
(rad/(N·m)).
"""

from __future__ import annotations

import math

from propid.core.stream.sample import Sample

#: A held sample: (x, y, cos θ, sin θ, θ, stamp_ns) — m, rad, ns.
Pose = tuple[float, float, float, float, float, int]
#: A validated sample's raw (x, y, θ, stamp_ns), before the compliance correction.
Raw = tuple[float, float, float, int]

#: Positions (m) and angle (rad) beyond ±1 km / ±1000 rad are bad input (their squares and
#: products downstream would overflow long before).
POSITION_LIMIT = 1.0e3
#: Forces beyond ±1 MN are bad input.
FORCE_LIMIT = 1.0e6


class InputCheck:
    """Validates samples and applies the compliance correction.

    Parameters
    ----------
    compliance, angular_compliance
        The arm's compliance, m/N and rad/(N·m); None for a rigid arm (no correction).
    """

    def __init__(self, compliance: float | None, angular_compliance: float | None) -> None:
        self.compensated = compliance is not None or angular_compliance is not None
        self._c = compliance if compliance is not None else 0.0
        self._c_theta = angular_compliance if angular_compliance is not None else 0.0
        self.reset()

    @property
    def correction(self) -> tuple[float, float]:
        """The compliances (m/N, rad/(N·m)) the poses are corrected by (0 when none)."""
        return self._c, self._c_theta

    def correct(self, compliance: float, angular_compliance: float) -> None:
        """Correct the poses from now on by these compliances (m/N, rad/(N·m)): what the
        segmenter learned on an uncalibrated arm (core/ident/anchor.py)."""
        self._c, self._c_theta = float(compliance), float(angular_compliance)
        self.compensated = True

    def reset(self) -> None:
        """Forget the last stamp and the counts."""
        self.counts: dict[str, int] = {}
        self.total = 0
        self.last_reason: str | None = None
        self.last_stamp: int | None = None

    def admit(self, sample: Sample) -> tuple[Pose, float] | str:
        """The corrected pose and the raw vertical force (N) of a good sample, or the reason
        a bad one is skipped (counted): ``validate`` then ``pose``."""
        raw = self.validate(sample)
        if isinstance(raw, str):
            return raw
        return self.pose(sample, raw), float(sample.fy)

    def validate(self, sample: Sample) -> Raw | str:
        """A good sample's raw (x, y, θ, stamp_ns), or the reason a bad one is skipped
        (counted; its stamp is not taken)."""
        try:
            stamp = sample.stamp_ns
            x, y, th, fy = sample.x, sample.y, sample.theta, sample.fy
            rest = (sample.vx, sample.vy, sample.omega, sample.fx, sample.torque)
        except AttributeError as exc:
            return self._bad(f"missing field: {getattr(exc, 'name', exc)}")
        if type(stamp) is not int:
            return self._bad("stamp_ns not an integer")
        try:
            finite = all(map(math.isfinite, (x, y, th, fy, *rest)))
        except TypeError:
            return self._bad("non-numeric field")
        except OverflowError:  # an integer too large for a float
            return self._bad("out-of-range field")
        if not finite:
            return self._bad("non-finite field")
        lim, flim = POSITION_LIMIT, FORCE_LIMIT
        if not (-lim < x < lim and -lim < y < lim and -lim < th < lim and -flim < fy < flim):
            return self._bad("out-of-range field")
        last = self.last_stamp
        if last is not None and stamp <= last:
            return self._bad("repeated stamp" if stamp == last else "earlier stamp")
        self.last_stamp = stamp
        return float(x), float(y), float(th), stamp

    def pose(self, sample: Sample, raw: Raw) -> Pose:
        """A validated sample's pose, corrected by the compliances set now."""
        x, y, th, stamp = raw
        if self.compensated:
            x -= self._c * sample.fx
            y -= self._c * sample.fy
            th -= self._c_theta * sample.torque
        return (x, y, math.cos(th), math.sin(th), th, stamp)

    def reject(self, reason: str) -> None:
        """Count a validated sample that a later check dropped (an outlier)."""
        self._bad(reason)

    def _bad(self, reason: str) -> str:
        self.counts[reason] = self.counts.get(reason, 0) + 1
        self.total += 1
        self.last_reason = reason
        return reason

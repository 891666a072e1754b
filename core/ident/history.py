"""The segmenter's sample history: the last admitted samples and the window's spread.

One ring holds the newest ``size`` poses (core/ident/inputs.py ``Pose``) and their raw
vertical force: the current window for fresh hypotheses, the samples boundary location walks
back through (core/ident/boundary.py), and the spread of the tip over the window,

    spread² = var X + var Y + ℓ² var θ   (m²; ℓ the lever arm, ``spread_lever``),

the "the window moved" test of single unknowns and pauses (docs/model.md, "Segmentation
tests"). The spread's sums are brought up to date only when it is asked for.
"""

from __future__ import annotations

import math

from propid.core.ident.inputs import Pose

_EMPTY: Pose = (0.0, 0.0, 1.0, 0.0, 0.0, 0)


class SampleHistory:
    """Ring of the last ``size`` ≥ 2 × ``window`` admitted samples.

    Parameters
    ----------
    window
        The test window (samples).
    size
        Samples held (at least two windows: the spread's sums need the window before).
    lever
        ℓ in the spread (m).
    """

    def __init__(self, window: int, size: int, lever: float) -> None:
        self.window_size = window
        self.size = max(size, 2 * window)
        self._lever2 = lever * lever
        self.reset()

    def reset(self) -> None:
        """Forget every sample."""
        #: Index of the latest sample (−1: none yet); sample k sits at slot k % size.
        self.latest = -1
        self._poses: list[Pose] = [_EMPTY] * self.size
        self._forces: list[float] = [0.0] * self.size
        self._side: list[tuple[float, float]] = [(0.0, 0.0)] * self.size  # (fx, τ)
        self._sums = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # Σd, Σd² of x, y, θ about _ref
        self._ref = (0.0, 0.0, 0.0)
        self._sums_at = -1  # the sample the sums are up to date with

    def push(self, pose: Pose, fy: float, fx: float = 0.0, torque: float = 0.0) -> int:
        """Hold one sample (its raw force, N and N·m); its index."""
        k = self.latest = self.latest + 1
        i = k % self.size
        self._poses[i] = pose
        self._forces[i] = fy
        self._side[i] = (fx, torque)
        return k

    def recorrect(self, dc: float, dc_theta: float) -> None:
        """Move every held pose by a change of the arm-compliance correction
        (core/ident/inputs.py): X − dc·fx, Y − dc·fy, θ − dc_θ·τ (m/N, rad/(N·m))."""
        for k in range(self.oldest(self.size), self.latest + 1):
            i = k % self.size
            x, y, th = self._moved(i, dc, dc_theta)
            self._poses[i] = (x, y, math.cos(th), math.sin(th), th, self._poses[i][5])
        self._sums_at = -1  # the spread's sums are recomputed when next asked for

    def window_points(
        self, dc: float = 0.0, dc_theta: float = 0.0
    ) -> list[tuple[float, float, float]]:
        """The current window's (x, y, θ), oldest first, moved as :meth:`recorrect` would by
        a further change of the correction (the held poses are not changed)."""
        first = self.oldest(self.window_size)
        return [self._moved(k % self.size, dc, dc_theta) for k in range(first, self.latest + 1)]

    def _moved(self, i: int, dc: float, dc_theta: float) -> tuple[float, float, float]:
        """Slot ``i``'s (x, y, θ) moved by a change (dc, dc_θ) of the correction."""
        x, y, _c, _s, th, _stamp = self._poses[i]
        fx, tq = self._side[i]
        return x - dc * fx, y - dc * self._forces[i], th - dc_theta * tq

    def pose(self, k: int) -> Pose:
        """Held sample ``k`` (one of the last ``size``)."""
        return self._poses[k % self.size]

    def stamp(self, k: int) -> int:
        """Stamp (ns) of held sample ``k``."""
        return self._poses[k % self.size][5]

    def oldest(self, depth: int) -> int:
        """Index of the oldest of the last ``depth`` samples (0 at the stream's start)."""
        return max(self.latest - depth + 1, 0)

    def poses(self, first: int) -> list[Pose]:
        """Held samples ``first`` … latest, oldest first."""
        return [self._poses[j % self.size] for j in range(first, self.latest + 1)]

    def forces(self, first: int) -> list[float]:
        """Raw vertical forces (N) of held samples ``first`` … latest, oldest first."""
        return [self._forces[j % self.size] for j in range(first, self.latest + 1)]

    def window(self) -> list[Pose]:
        """The current window's samples, oldest first (fewer at the stream's start)."""
        return self.poses(self.oldest(self.window_size))

    def spread2(self) -> float:
        """The window's spread² (m², module docstring), never negative."""
        if self._sums_at != self.latest:
            self._sync_sums()
        n = min(self.latest + 1, self.window_size)
        sx, sy, st, sxx, syy, stt = self._sums
        v = (sxx - sx * sx / n + syy - sy * sy / n + self._lever2 * (stt - st * st / n)) / n
        return v if v > 0.0 else 0.0

    def _sync_sums(self) -> None:
        """Bring the shifted sums of the window's x, y, θ and their squares up to the latest
        sample. The reference is the sample at each multiple of the window (the sums are then
        recomputed from the window: no drift); each later sample adds its deviations and
        drops those of the sample a window older."""
        w, k, j = self.window_size, self.latest, self._sums_at
        k0 = k - k % w  # the latest reference sample
        if j < k0:
            x0, y0, t0 = self._ref = self._reference(k0)
            sums = self._window_sums(k0, x0, y0, t0)
            j = k0
        else:
            x0, y0, t0 = self._ref
            sums = self._sums
        sx, sy, st, sxx, syy, stt = sums
        for i in range(j + 1, k + 1):
            r = self.pose(i)
            dx, dy, dt = r[0] - x0, r[1] - y0, r[4] - t0
            if i >= w:
                r = self.pose(i - w)
                ox, oy, ot = r[0] - x0, r[1] - y0, r[4] - t0
                sx, sy, st = sx + (dx - ox), sy + (dy - oy), st + (dt - ot)
                sxx = sxx + (dx * dx - ox * ox)
                syy = syy + (dy * dy - oy * oy)
                stt = stt + (dt * dt - ot * ot)
            else:
                sx, sy, st = sx + dx, sy + dy, st + dt
                sxx, syy, stt = sxx + dx * dx, syy + dy * dy, stt + dt * dt
        self._sums = (sx, sy, st, sxx, syy, stt)
        self._sums_at = k

    def _reference(self, k0: int) -> tuple[float, float, float]:
        r = self.pose(k0)
        return r[0], r[1], r[4]

    def _window_sums(
        self, k0: int, x0: float, y0: float, t0: float
    ) -> tuple[float, float, float, float, float, float]:
        """Shifted sums over the samples k0 − window + 1 … k0 − 1 (none when k0 is 0)."""
        sx = sy = st = sxx = syy = stt = 0.0
        if k0:
            for i in range(k0 - self.window_size + 1, k0):
                r = self.pose(i)
                dx, dy, dt = r[0] - x0, r[1] - y0, r[4] - t0
                sx += dx
                sy += dy
                st += dt
                sxx += dx * dx
                syy += dy * dy
                stt += dt * dt
        return sx, sy, st, sxx, syy, stt

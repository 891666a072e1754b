"""Locating a detected subtask boundary in hindsight (issue 5: boundary delay).

The segmenter *decides* a transition late: the next subtask's first window must pass its
test, and while the current subtask's windows still pass (both constraints explain the data,
e.g. the hole corner still touching the peg as its corner reaches the bottom) the next one is
not taken. Where the boundary *lies* is a separate question, answered once the transition is
decided, from the samples held since (paper §III-A leaves it at the first accepted window):

- contact → contact (``accepted``): with the new subtask's window fit (or its known
  properties), walk back from the newest sample while every contact's residual stays within
  ``sigma`` robust standard deviations (at least ``floor``, the sensor noise) of its level
  over the newest samples; the boundary is the earliest sample of that run. An isolated
  outlier is tolerated; ``run`` consecutive misses end it.
- force-gated (carry → contact, contact → release or retry): the gate filters the vertical
  force (core/ident/acceptance.py ForceGate), which delays it by its time constant; walk back from
  the gate's switch while the raw force is already on the new side of ``share`` × the
  threshold.

All functions take the held samples as a sequence, oldest first, and return an index into it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

from propid.core.ident.config import SegmenterConfig
from propid.core.ident.history import SampleHistory
from propid.core.ident.hypothesis import Hypothesis
from propid.core.ident.inputs import Pose
from propid.core.model.properties import Contact

__all__ = ["BoundaryLocator", "force_start", "residual_check", "walk_back"]

#: A held sample: (x, y, cos θ, sin θ, θ, stamp_ns) as the segmenter's ring holds it.
Held = Pose


def walk_back(ok: Callable[[int], bool], newest: int, oldest: int, run: int = 3) -> int:
    """Earliest index j in [oldest, newest] such that samples j..newest pass ``ok`` with no
    ``run`` consecutive failures, and j itself passes; ``newest`` if none passes."""
    best = newest
    misses = 0
    for j in range(newest, oldest - 1, -1):
        if ok(j):
            best = j
            misses = 0
        else:
            misses += 1
            if misses >= run:
                break
    return best


def residual_check(
    tests: Sequence[Any], held: Sequence[Held], sigma: float, floor: float, newest: int
) -> Callable[[int], bool] | None:
    """``ok(j)``: the held sample j is explained by every test of the new subtask.

    Each test is a core/ident/hypothesis.py ``ContactTest`` after its window passed, with its
    core/model/regressors.py ``model`` and substituted values ``q``: a residual test (``res`` set:
    ``model.residual`` gives r², so its magnitude |r| is used) or a window fit (``fit.theta``:
    the signed residual τ − φ·θ̂ of ``model.row``). Its in-contact level is taken, robustly,
    from the ``newest`` held samples (the end of the accepted window, past the boundary when
    the decision came late): centre c = median, scale s = 1.4826·MAD. A sample passes when
    |v − c| ≤ sigma·max(s, floor) (m) for every test. None when a test has no fit."""
    n = len(held)
    tail = [held[j] for j in range(max(0, n - newest), n)]
    checks: list[Callable[[Held], bool]] = []
    for t in tests:
        m = t.model
        if t.res is not None:
            fn = _magnitude(m.residual, t.q)
        elif t.fit is not None:
            fn = _signed(m.row, t.q, t.fit.theta)
        else:
            return None
        v = sorted(fn(smp) for smp in tail)
        c = _median(v)
        s = 1.4826 * _median(sorted(abs(x - c) for x in v))
        lim = sigma * max(s, floor)
        checks.append(_within(fn, c, lim))

    def ok(j: int) -> bool:
        smp = held[j]
        return all(chk(smp) for chk in checks)

    return ok


def _median(v: Sequence[float]) -> float:
    n = len(v)
    return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])


def _within(fn: Callable[[Held], float], c: float, lim: float) -> Callable[[Held], bool]:
    def chk(smp: Held) -> bool:
        return abs(fn(smp) - c) <= lim

    return chk


def _magnitude(res: Callable[..., float], q: tuple) -> Callable[[Held], float]:
    def fn(smp: Held) -> float:
        return math.sqrt(res(smp[0], smp[1], smp[2], smp[3], smp[4], q))

    return fn


def _signed(row: Callable[..., Any], q: tuple, theta: tuple[float, ...]) -> Callable[[Held], float]:
    def fn(smp: Held) -> float:
        phi, tau = row(smp[0], smp[1], smp[2], smp[3], smp[4], q)
        return tau - math.fsum(p * t for p, t in zip(phi, theta, strict=True))

    return fn


def force_start(
    fy: Sequence[float], switch: int, oldest: int, threshold: float, share: float, on: bool
) -> int:
    """Index where the contact force changed, walking back from the gate's ``switch`` (the
    first sample on the new side of the filtered gate): while the raw vertical force is below
    ``share × threshold`` (``on``: contact began) or above it (contact ended)."""
    lim = share * threshold
    j = switch
    while j > oldest and ((fy[j - 1] < lim) if on else (fy[j - 1] > lim)):
        j -= 1
    return j


class BoundaryLocator:
    """Where a decided transition's boundary lies, from the held samples (module docstring).

    Parameters
    ----------
    config
        ``locate_sigma``, ``locate_floor``, ``locate_force``, ``force_threshold``.
    history
        The segmenter's sample history.
    depth
        Samples back the boundary may be located (``locate_history``).
    """

    def __init__(self, config: SegmenterConfig, history: SampleHistory, depth: int) -> None:
        self.config = config
        self.history = history
        self.depth = depth

    def base(self) -> int:
        """Index of the oldest sample a boundary may be located at."""
        return self.history.oldest(self.depth)

    def contact(
        self, start_k: int, first_k: int, hyp: Hypothesis | None, carried: Sequence[Contact]
    ) -> int:
        """Boundary of an accepted (contact → contact) transition decided at window start
        ``start_k``: the earliest sample ≥ ``first_k`` from which the new subtask's
        hypothesis ``hyp`` (after its window passed) explains every held sample; ``start_k``
        when location is off or impossible. Only the contacts it adds to the ``carried``
        ones mark where it begins: one that carries over says nothing about the boundary,
        and its residual level may drift through both subtasks."""
        base = self.base()
        start_k = max(start_k, base)
        cfg = self.config
        if cfg.locate_sigma <= 0.0 or hyp is None:
            return start_k
        old = {c.value for c in carried}
        tests = [t for t in hyp.gates if t.contact not in old] or hyp.gates
        hist = self.history
        held = hist.poses(base)
        ok = residual_check(tests, held, cfg.locate_sigma, cfg.locate_floor, hist.window_size // 2)
        if ok is None:
            return start_k
        return base + walk_back(ok, hist.latest - base, max(first_k, base) - base)

    def force(self, start_k: int, first_k: int, on: bool) -> int:
        """Boundary of a force-gated transition whose gate switched at ``start_k``: where the
        raw force crossed (``on``: contact began), not before ``first_k``."""
        base = self.base()
        oldest = max(first_k, base)
        start_k = max(start_k, base)
        cfg = self.config
        if cfg.locate_force <= 0.0 or start_k <= oldest:
            return start_k
        fy = self.history.forces(base)
        j = force_start(
            fy, start_k - base, oldest - base, cfg.force_threshold, cfg.locate_force, on
        )
        return base + j

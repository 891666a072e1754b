"""Scoring identification against ground truth (pure functions, SI units in and out).

- Property errors: estimate − truth per key (PROPERTY_KEYS; metres, slope dimensionless).
- Calibration: is the truth within ±k reported std (k = 2)?
- Segmentation: truth label runs and transitions (TruthBlock labels, docs/model.md task table),
  the operator's switch presses (rising edges), and per boundary the delay of the automatic
  segmentation (IdentifyResult intervals) and of the switch against the true transition.

Delay convention: ``detected − true`` in ns (positive = late). The automatic boundary of a
true transition into subtask j is the start of the automatic interval of subtask j nearest
to it within ``max_lag_ns``; the switch boundary is the press paired with it in order (the
operator presses once per perceived contact change, core/sim/operator.py).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from propid.core.model.properties import PROPERTY_KEYS

#: The paper's Table 1 (reference rig): key → (direct measurement, estimate) in mm
#: (slope dimensionless); each value ± 0.5 (measured) / ± 1 (estimated), slope ± 0.1 / 0.5.
PAPER_TABLE1: dict[str, tuple[float, float]] = {
    "peg_width": (12.7, 11.2),
    "peg_length": (52.5, 53.4),
    "table_slope": (0.0, 0.03),
    "table_offset": (-80.0, -79.1),
    "hole_corner_x": (53.0, 52.5),
    "hole_corner_y": (-80.0, -81.08),
    "hole_right_wall": (80.0, 77.3),
    "hole_width": (27.0, 24.8),
}


def paper_errors() -> dict[str, float]:
    """|estimate − direct| of the paper's Table 1 (mm; slope dimensionless)."""
    return {k: abs(e - d) for k, (d, e) in PAPER_TABLE1.items()}


#: A labelled run: (subtask 1..7, start_ns, end_ns), end exclusive.
Run = tuple[int, int, int]


def _value(est: Any) -> tuple[float, float] | None:
    """(value, std) of one estimate entry ({"value","std"} mapping or an object), or None."""
    if est is None:
        return None
    if isinstance(est, Mapping):
        v, s = est.get("value"), est.get("std", math.nan)
    else:
        v, s = getattr(est, "value", None), getattr(est, "std", math.nan)
    if v is None or not math.isfinite(float(v)):
        return None
    return float(v), float(s) if s is not None else math.nan


def property_errors(
    estimates: Mapping[str, Any], truth: Mapping[str, float]
) -> dict[str, float | None]:
    """estimate − truth for every key of ``truth`` (None when not identified)."""
    out: dict[str, float | None] = {}
    for k, t in truth.items():
        vs = _value(estimates.get(k))
        out[k] = None if vs is None else vs[0] - float(t)
    return out


def covered(
    estimates: Mapping[str, Any], truth: Mapping[str, float], k: float = 2.0
) -> dict[str, bool | None]:
    """Truth within ±k std of the estimate, per key (None when not identified; a missing or
    non-finite std never covers)."""
    out: dict[str, bool | None] = {}
    for key, t in truth.items():
        vs = _value(estimates.get(key))
        if vs is None:
            out[key] = None
            continue
        v, s = vs
        out[key] = bool(math.isfinite(s) and abs(v - float(t)) <= k * s)
    return out


def all_identified(estimates: Mapping[str, Any], keys: Iterable[str] = PROPERTY_KEYS) -> bool:
    """Every key has a finite estimate."""
    return all(_value(estimates.get(k)) is not None for k in keys)


def median_p95(values: Iterable[float]) -> tuple[float, float]:
    """Median and 95th percentile of |values| (nan when empty)."""
    a = np.abs(np.asarray([v for v in values if v is not None and math.isfinite(v)], float))
    if a.size == 0:
        return math.nan, math.nan
    return float(np.median(a)), float(np.percentile(a, 95))


def share(flags: Iterable[bool | None]) -> float:
    """Share of True among the flags, None counted as False (nan when empty)."""
    f = list(flags)
    return sum(1 for x in f if x) / len(f) if f else math.nan


# --------------------------------------------------------------------------- segments


def label_runs(
    stamps_ns: Sequence[int] | np.ndarray, labels: Sequence[int] | np.ndarray
) -> list[Run]:
    """Runs of equal labels: (label, start_ns, end_ns), end = next run's start (the last run
    ends one step after its last stamp)."""
    st = np.asarray(stamps_ns, dtype=np.int64)
    lb = np.asarray(labels, dtype=np.int64)
    if st.size == 0:
        return []
    step = int(st[1] - st[0]) if st.size > 1 else 1
    cut = np.flatnonzero(np.diff(lb)) + 1
    starts = np.concatenate(([0], cut))
    ends = np.concatenate((cut, [st.size]))
    out = []
    for a, b in zip(starts, ends, strict=True):
        end = int(st[b]) if b < st.size else int(st[-1]) + step
        out.append((int(lb[a]), int(st[a]), end))
    return out


def transitions(runs: Sequence[Run]) -> list[tuple[int, int, int]]:
    """(stamp_ns, from_subtask, to_subtask) at every run change."""
    return [(b[1], a[0], b[0]) for a, b in zip(runs[:-1], runs[1:], strict=True)]


def switch_presses(
    stamps_ns: Sequence[int] | np.ndarray, pressed: Sequence[bool] | np.ndarray
) -> list[int]:
    """Stamps of the switch's rising edges (pressed after not pressed)."""
    st = np.asarray(stamps_ns, dtype=np.int64)
    p = np.asarray(pressed, dtype=bool)
    if p.size == 0:
        return []
    edge = np.flatnonzero(p & ~np.concatenate(([False], p[:-1])))
    return [int(st[i]) for i in edge]


def switch_runs(presses: Sequence[int], truth: Sequence[Run]) -> list[Run]:
    """The manual segmentation: the i-th press starts the subtask the truth entered at its
    i-th transition (the operator knows what they did, only late); spans the truth's range."""
    if not truth:
        return []
    trs = transitions(truth)
    start, end = truth[0][1], truth[-1][2]
    out: list[Run] = []
    label, t0 = truth[0][0], start
    for p, (_, _, to) in zip(presses, trs, strict=False):
        p = min(max(p, t0), end)
        out.append((label, t0, p))
        label, t0 = to, p
    out.append((label, t0, end))
    return [r for r in out if r[2] > r[1]]


def interval_runs(intervals: Iterable[Any], end_ns: int) -> list[Run]:
    """Automatic runs from identify intervals (objects or dicts with subtask, start_ns,
    end_ns); an open last interval ends at ``end_ns``."""
    out = []
    for i in intervals:
        d = i if isinstance(i, Mapping) else i.__dict__
        e = d["end_ns"] if d["end_ns"] is not None else end_ns
        out.append((int(d["subtask"]), int(d["start_ns"]), int(e)))
    return out


@dataclass(frozen=True)
class BoundaryDelay:
    """One true transition and how late each segmentation found it (ns; None = missed)."""

    from_subtask: int
    to_subtask: int
    truth_ns: int
    auto_ns: int | None
    switch_ns: int | None

    @property
    def auto_delay_ns(self) -> int | None:
        return None if self.auto_ns is None else self.auto_ns - self.truth_ns

    @property
    def switch_delay_ns(self) -> int | None:
        return None if self.switch_ns is None else self.switch_ns - self.truth_ns


def boundary_delays(
    truth: Sequence[Run],
    auto: Sequence[Run],
    presses: Sequence[int],
    max_lag_ns: int = 2_000_000_000,
) -> list[BoundaryDelay]:
    """Per true transition: nearest automatic start of the same subtask within
    ``max_lag_ns`` (each used once), and the press paired with it in order."""
    trs = transitions(truth)
    used: set[int] = set()
    out = []
    for i, (t, a, b) in enumerate(trs):
        best, best_d = None, max_lag_ns + 1
        for j, (lab, s, _) in enumerate(auto):
            if lab != b or j == 0 or j in used:
                continue
            d = abs(s - t)
            if d < best_d:
                best, best_d = j, d
        auto_ns = None
        if best is not None:
            used.add(best)
            auto_ns = auto[best][1]
        sw = presses[i] if i < len(presses) and abs(presses[i] - t) <= max_lag_ns else None
        out.append(BoundaryDelay(a, b, t, auto_ns, sw))
    return out


def overlap_share(reference: Sequence[Run], other: Sequence[Run]) -> float:
    """Share of the reference's time where ``other`` has the same label."""
    total = sum(e - s for _, s, e in reference)
    if total <= 0:
        return math.nan
    same = 0
    for la, sa, ea in reference:
        for lb, sb, eb in other:
            if la == lb:
                same += max(0, min(ea, eb) - max(sa, sb))
    return same / total

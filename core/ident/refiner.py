"""The joint refinement (core/refine.py) as a stepped, bounded recorder for the live path.

``Refiner(task, config).update(sample, state)`` after each ``Segmenter.update(sample)``
keeps, per good sample, only what the refinement needs: x, y, θ, fx, fy, τ (float64), the
stamp (int64) and the state's subtask, attempt and accepted flag (int32) — 68 bytes, in
``array`` buffers grown by append. Skipped states (bad input) are counted, not stored. At
most ``RefineConfig.max_samples`` samples are held (default 2 h at 50 Hz ≈ 24 MB); beyond it
the oldest 1/64 are dropped at once and counted (``dropped``).

``result(intervals)`` (``Segmenter.intervals()``) marks the accepted samples exactly as
core/refine.py ``accepted_indices`` does (each accepted state's window of ``window`` good
samples, clipped to its interval less ``guard`` at each end), vectorised, builds the same
rows in the same order and runs ``refine_data``: with nothing dropped it equals
``refine(samples, identify(samples, keep_states=True))`` bit for bit. After drops, an
interval that began before the oldest held sample starts at that sample without a guard.

``identify_refined(samples)`` runs the segmenter once with a Refiner (no kept states): the
offline path of ``propid identify`` and bench/accuracy.py.

Live use: ``reset()`` with the segmenter (a new trial: the fit assumes one geometry),
``update(sample, seg.update(sample))`` per sample (≈ 1.4 µs), and ``result(seg.intervals())``
when the estimates are wanted (≈ 20 ms for a 15 s trial; memoised while nothing changed) —
e.g. on a subtask exit or a query, not per sample; publish
``final_estimates(chained, result)`` (core/refine.py).
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import numpy as np

from propid.core.ident.config import SegmenterConfig
from propid.core.ident.identify import IdentifyResult
from propid.core.ident.refine import RefineConfig, RefineResult, data_end, refine_data
from propid.core.ident.segmenter import Event, Segmenter
from propid.core.model.properties import Contact
from propid.core.model.task import TaskDecomposition, load_task

#: Floats stored per sample: x, y, θ, fx, fy, τ.
_NF = 6
#: Ints stored per sample: subtask, attempt, accepted.
_NI = 3
#: Bytes per held sample (float64 × 6, int64 stamp, int32 × 3).
BYTES_PER_SAMPLE = 8 * _NF + 8 + 4 * _NI


class Refiner:
    """Stepped recorder for the joint refinement (module docstring). ``window``/``guard``
    (samples) are the segmenter's (None → ``config.window`` / ``config.boundary_guard``,
    whose None is half a window)."""

    def __init__(
        self,
        task: TaskDecomposition | None = None,
        config: RefineConfig | None = None,
        window: int | None = None,
        guard: int | None = None,
    ) -> None:
        self.task = task if task is not None else load_task(None)
        self.config = config if config is not None else RefineConfig()
        self.window = int(window if window is not None else self.config.window)
        g = guard if guard is not None else self.config.boundary_guard
        self.guard = int(g if g is not None else self.window // 2)
        self.max_samples = self.config.max_samples
        self._drop = max(1, self.max_samples // 64)
        self._contacts = {sp.index: tuple(sp.contacts) for sp in self.task.subtasks}
        self.reset()

    def reset(self) -> None:
        """Forget every sample (a new trial)."""
        self._f = array("d")
        self._st = array("q")
        self._i = array("i")
        self.dropped = 0
        self.skipped = 0
        self.bad = 0
        self._memo: tuple[tuple[Any, ...], RefineResult] | None = None

    def __len__(self) -> int:
        return len(self._st)

    @property
    def nbytes(self) -> int:
        """Bytes of the held samples' buffers (not counting over-allocation)."""
        return len(self._st) * BYTES_PER_SAMPLE

    def update(self, sample: Any, state: Any) -> None:
        """Record one sample with the segmenter's state for it (``Segmenter.update``).
        Skipped states are counted; a sample whose fields cannot be read (the segmenter
        would have skipped it) is counted in ``bad``; never raises on data."""
        try:
            if state.skipped:
                self.skipped += 1
                return
            if isinstance(sample, Mapping):
                g = sample.get
                row = (float(g("x")), float(g("y")), float(g("theta")), float(g("fx", 0.0)),
                       float(g("fy")), float(g("torque", 0.0)))  # fmt: skip
            else:
                row = (float(sample.x), float(sample.y), float(sample.theta),
                       float(sample.fx), float(sample.fy), float(sample.torque))  # fmt: skip
            meta = (int(state.subtask), int(state.attempt), 1 if state.accepted else 0)
            stamp = int(state.stamp_ns)
        except (AttributeError, TypeError, ValueError, OverflowError):
            self.bad += 1
            return
        if len(self._st) >= self.max_samples:
            k = min(self._drop, len(self._st))
            del self._f[: _NF * k]
            del self._st[:k]
            del self._i[: _NI * k]
            self.dropped += k
        self._f.extend(row)
        self._st.append(stamp)
        self._i.extend(meta)

    def result(self, intervals: Sequence[Any]) -> RefineResult:
        """The joint refinement over the held samples (``Segmenter.intervals()``); the same
        object again while neither the samples nor the intervals changed. A numerical
        failure gives ``ok`` False with the reason in ``message``, not an exception."""
        n = len(self._st)
        if n == 0:
            return RefineResult(message="no samples", dropped=self.dropped)
        key = (n, self.dropped, tuple(_interval_key(iv) for iv in intervals))
        if self._memo is not None and self._memo[0] == key:
            return self._memo[1]
        try:
            res = refine_data(self._rows(intervals), self.config)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            res = RefineResult(message=f"refinement failed: {exc}")
        res.n_samples = n
        res.dropped = self.dropped
        self._memo = (key, res)
        return res

    # -- private -------------------------------------------------------------------------

    def _marks(self, intervals: Sequence[Any]) -> list[tuple[int, np.ndarray]]:
        """(subtask, sorted positions) of the accepted samples per (subtask, attempt), in
        the order core/refine.py ``accepted_indices`` first marks each."""
        stamps = np.array(self._st, dtype=np.int64)
        meta = np.array(self._i, dtype=np.int64).reshape(-1, _NI)
        n, w, guard = stamps.size, self.window, self.guard
        bounds: dict[tuple[int, int], list[tuple[int, int]]] = {}
        for iv in intervals:
            d = iv if isinstance(iv, Mapping) else iv.__dict__
            start, end = d["start_ns"], data_end(d)
            if self.dropped and start < stamps[0]:
                lo = 0  # began before the oldest held sample: no front guard
            else:
                lo = int(np.searchsorted(stamps, start, side="left")) + guard
            hi = int(np.searchsorted(stamps, end, side="left")) if end is not None else n
            bounds.setdefault((int(d["subtask"]), int(d["attempt"])), []).append((lo, hi - guard))
        acc = np.flatnonzero(meta[:, 2])
        out: list[tuple[int, int, np.ndarray]] = []
        if acc.size == 0:
            return []
        keys = meta[acc, 0] * (1 << 32) + meta[acc, 1]
        for key in np.unique(keys):
            js = acc[keys == key]
            sub, att = int(key >> 32), int(key & 0xFFFFFFFF)
            a_all = np.empty(0, np.int64)
            b_all = np.empty(0, np.int64)
            first = np.empty(0, np.int64)
            free = np.ones(js.size, bool)
            for lo, hs in bounds.get((sub, att), []):
                hit = free & (js >= lo) & (js < hs + guard)
                free &= ~hit
                j = js[hit]
                a, b = np.maximum(j - w + 1, lo), np.minimum(j, hs - 1)
                ok = b >= a
                a_all = np.concatenate((a_all, a[ok]))
                b_all = np.concatenate((b_all, b[ok]))
                first = np.concatenate((first, j[ok]))
            if first.size == 0:
                continue
            diff = np.zeros(n + 1, np.int64)
            np.add.at(diff, a_all, 1)
            np.add.at(diff, b_all + 1, -1)
            out.append((int(first.min()), sub, np.flatnonzero(np.cumsum(diff[:n]) > 0)))
        out.sort(key=lambda t: t[0])
        return [(sub, idx) for _, sub, idx in out]

    def _rows(self, intervals: Sequence[Any]) -> dict[Contact, np.ndarray]:
        """Rows [x, y, cos θ, sin θ, θ, fx, fy, τ] per active contact, as
        core/refine.py ``contact_data`` builds them."""
        f = np.array(self._f, dtype=float).reshape(-1, _NF)
        parts: dict[Contact, list[np.ndarray]] = {}
        for sub, idx in self._marks(intervals):
            contacts = self._contacts.get(sub)
            if not contacts:
                continue
            v = f[idx]
            th = v[:, 2]
            c = np.fromiter(map(math.cos, th.tolist()), float, th.size)
            s = np.fromiter(map(math.sin, th.tolist()), float, th.size)
            block = np.column_stack((v[:, 0], v[:, 1], c, s, th, v[:, 3], v[:, 4], v[:, 5]))
            for cc in contacts:
                parts.setdefault(cc, []).append(block)
        return {cc: np.concatenate(b) for cc, b in parts.items()}


def _interval_key(iv: Any) -> tuple[Any, ...]:
    d = iv if isinstance(iv, Mapping) else iv.__dict__
    return (d["subtask"], d["attempt"], d["start_ns"], d["end_ns"], d.get("data_end_ns"))


def identify_refined(
    samples: Iterable[Any],
    task: TaskDecomposition | None = None,
    config: SegmenterConfig | None = None,
    refine_config: RefineConfig | None = None,
) -> tuple[IdentifyResult, RefineResult]:
    """``identify(samples, task, config)`` and the joint refinement in one pass, without
    keeping the states; the Refiner takes the segmenter's window and boundary guard."""
    seg = Segmenter(task, config, details=False)
    ref = Refiner(seg.task, refine_config, seg.config.window, seg.config.boundary_guard)
    events: list[Event] = []
    n = 0
    update, record = seg.update, ref.update
    for sample in samples:
        st = update(sample)
        record(sample, st)
        n += 1
        if st.events:
            events.extend(st.events)
    est = seg.estimates()
    intervals = seg.intervals()
    res = IdentifyResult(
        estimates=est.to_dict(),
        intervals=intervals,
        events=events,
        n_samples=n,
        bad_counts=seg.bad_counts,
        final=est,
    )
    return res, ref.result(intervals)

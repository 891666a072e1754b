"""The joint refinement (core/refine.py) as a stepped, bounded recorder for the live path.

``Refiner(task, config).update(sample, state)`` after each ``Segmenter.update(sample)``
keeps, per good sample, only what the refinement needs: x, y, θ, fx, fy, τ (float64), the
stamp (int64) and the state's subtask, attempt and accepted flag (int32) — 68 bytes, in
``array`` buffers grown by append. Skipped states (bad input) are counted, not stored. At
most ``RefineConfig.max_samples`` samples are held (default 2 h at 50 Hz ≈ 24 MB); beyond it
the oldest 1/64 are dropped at once and counted (``dropped``).

``result(intervals)`` (``Segmenter.intervals()``) selects the accepted samples and builds
their rows through core/ident/accepted.py, as ``refine`` over kept states does, and runs
``refine_data``: with nothing dropped it equals ``refine(samples, identify(samples,
keep_states=True))`` bit for bit. After drops, an interval that began before the oldest held
sample starts at that sample without a guard. The offline loop is core/ident/identify.py
``identify(samples, refine=RefineConfig())``.

Live use: ``reset()`` with the segmenter (a new trial: the fit assumes one geometry),
``update(sample, seg.update(sample))`` per sample (≈ 1.4 µs), and ``result(seg.intervals())``
when the estimates are wanted (≈ 20 ms for a 15 s trial; memoised while nothing changed) —
e.g. on a subtask exit or a query, not per sample; publish
``final_estimates(chained, result)`` (core/refine.py).
"""

from __future__ import annotations

from array import array
from bisect import bisect_left
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from propid.core.ident.accepted import N_VALUES, contact_rows, select_accepted
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.records import Interval, SegmenterState
from propid.core.ident.refine import (
    RefineConfig,
    RefineResult,
    force_variation,
    refine_data,
    task_contacts,
)
from propid.core.model.task import TaskDecomposition, load_task
from propid.core.stream.sample import Sample

if TYPE_CHECKING:
    from propid.core.ident.identify import IdentifyResult

#: Floats stored per sample: x, y, θ, fx, fy, τ.
_NF = N_VALUES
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
        self._contacts = task_contacts(self.task)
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

    def update(self, sample: Sample, state: SegmenterState) -> None:
        """Record one sample with the segmenter's state for it (``Segmenter.update``).
        Skipped states are counted; a sample whose fields cannot be read (the segmenter
        would have skipped it) is counted in ``bad``; never raises on data."""
        try:
            if state.skipped:
                self.skipped += 1
                return
            row = (float(sample.x), float(sample.y), float(sample.theta),
                   float(sample.fx), float(sample.fy), float(sample.torque))  # fmt: skip
            meta = (int(state.subtask), int(state.attempt), 1 if state.accepted else 0)
            stamp = int(state.stamp_ns)
        except (AttributeError, TypeError, ValueError, OverflowError):
            self.bad += 1
            return
        self._append(row, meta, stamp)

    def record(
        self, sample: Sample, subtask: int, attempt: int, accepted: bool, stamp: int
    ) -> None:
        """Record one admitted sample (its fields already checked) with the segmenter's
        subtask (1-based), attempt and accepted flag: :meth:`update` without a state (the
        segmenter's own recorder, core/ident/anchor.py)."""
        # the fields are finite numbers (admitted): the array converts them
        row = (sample.x, sample.y, sample.theta, sample.fx, sample.fy, sample.torque)
        self._append(row, (subtask, attempt, 1 if accepted else 0), stamp)

    def _append(self, row: tuple[float, ...], meta: tuple[int, int, int], stamp: int) -> None:
        if len(self._st) >= self.max_samples:
            k = min(self._drop, len(self._st))
            del self._f[: _NF * k]
            del self._st[:k]
            del self._i[: _NI * k]
            self.dropped += k
        self._f.extend(row)
        self._st.append(stamp)
        self._i.extend(meta)

    def result(
        self, intervals: Sequence[Interval], start: Mapping[str, float] | None = None
    ) -> RefineResult:
        """The joint refinement over the held samples (``Segmenter.intervals()``), fitted
        from ``start`` too where given (``Segmenter.refine_start``; core/ident/refine.py
        ``refine_data``); the same object again while neither the samples, the intervals
        nor ``start`` changed. A numerical failure gives ``ok`` False with the reason in
        ``message``, not an exception."""
        n = len(self._st)
        if n == 0:
            return RefineResult(message="no samples", dropped=self.dropped)
        hint = tuple(sorted(start.items())) if start else ()
        key = (n, self.dropped, tuple(_interval_key(iv) for iv in intervals), hint)
        if self._memo is not None and self._memo[0] == key:
            return self._memo[1]
        try:
            res = refine_data(self.rows(intervals), self.config, start)
        except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
            res = RefineResult(message=f"refinement failed: {exc}")
        res.n_samples = n
        res.dropped = self.dropped
        self._memo = (key, res)
        return res

    def force_variation(self, since_ns: int | None = None) -> float:
        """``refine.force_variation`` over each subtask's accepted held samples from
        ``since_ns`` on (the anchoring's cheap check before it builds the rows: no copy of
        the buffers)."""
        start = self._first(since_ns)
        n = len(self._st) - start
        if n < 2:
            return 0.0
        f = np.frombuffer(self._f, dtype=float).reshape(-1, _NF)[start:]
        meta = np.frombuffer(self._i, dtype=np.int32).reshape(-1, _NI)[start:]
        keep = np.flatnonzero(meta[:, 2] == 1)
        if keep.size < 2:
            return 0.0
        sub = meta[keep, 0]
        order = np.argsort(sub, kind="stable")
        cuts = np.flatnonzero(np.diff(sub[order])) + 1
        fx, fy = f[keep, 3][order], f[keep, 4][order]
        return force_variation(zip(np.split(fx, cuts), np.split(fy, cuts), strict=True))

    def rows(
        self, intervals: Sequence[Interval], since_ns: int | None = None
    ) -> dict[Any, np.ndarray]:
        """Rows per active contact of the accepted held samples (core/ident/accepted.py):
        what ``result`` fits, and the anchoring's refit (core/ident/anchor.py: one cycle's,
        the held samples from ``since_ns`` on, with that cycle's ``intervals``)."""
        start = self._first(since_ns)
        stamps = np.array(self._st[start:], dtype=np.int64)
        meta = np.array(self._i[_NI * start :], dtype=np.int64).reshape(-1, _NI)
        values = np.array(self._f[_NF * start :], dtype=float).reshape(-1, _NF)
        marks = select_accepted(
            stamps, meta, intervals, self.window, self.guard, clipped=self.dropped > 0
        )
        return contact_rows(values, stamps, marks, self._contacts)

    def recent_rows(self, n: int, subtask: int) -> dict[Any, np.ndarray]:
        """Rows of the latest ``n`` held samples as the contacts of ``subtask`` (1-based):
        a candidate window, not yet accepted anywhere (core/ident/anchor.py
        ``Anchor.reconsider``)."""
        start = max(len(self._st) - n, 0)
        stamps = np.array(self._st[start:], dtype=np.int64)
        if stamps.size == 0:
            return {}
        values = np.array(self._f[_NF * start :], dtype=float).reshape(-1, _NF)
        marks = [(subtask, 0, np.arange(stamps.size))]
        return contact_rows(values, stamps, marks, self._contacts)

    def _first(self, since_ns: int | None) -> int:
        """Index of the first held sample stamped at or after ``since_ns`` (0 for None)."""
        return 0 if since_ns is None else bisect_left(self._st, since_ns)


def _interval_key(iv: Interval) -> tuple[Any, ...]:
    return (iv.subtask, iv.attempt, iv.start_ns, iv.end_ns, iv.data_end_ns)


def identify_refined(
    samples: Iterable[Sample],
    task: TaskDecomposition | None = None,
    config: SegmenterConfig | None = None,
    refine_config: RefineConfig | None = None,
) -> tuple[IdentifyResult, RefineResult]:
    """``identify(samples, task, config, refine=refine_config or RefineConfig())`` as the
    pair (result, result.refined), for callers written before ``identify`` took ``refine``."""
    from propid.core.ident.identify import identify  # identify imports this module

    res = identify(samples, task, config, refine=refine_config or RefineConfig())
    assert res.refined is not None
    return res, res.refined

"""Offline identification: the live segmenter (and joint refinement) over a stream.

``identify(samples, task=None, config=None, keep_states=False, refine=None)`` — replay and
reports use exactly the code the live service runs: ``Segmenter.update``/``step``
(core/ident/segmenter.py) and, with ``refine``, the stepped ``Refiner``
(core/ident/refiner.py) fed each sample's state.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from propid.core.ident.config import SegmenterConfig
from propid.core.ident.estimator import Estimates
from propid.core.ident.refine import RefineConfig, RefineResult
from propid.core.ident.segmenter import Event, Interval, Segmenter, SegmenterState
from propid.core.model.task import TaskDecomposition
from propid.core.stream.sample import Sample


@dataclass
class IdentifyResult:
    """Estimates ``{KEY: {"value", "std", ...}}`` (SI), subtask intervals, events, bad-input
    counts, the per-sample states when asked for, and the joint refinement when asked for
    (``refined``; publish ``final_estimates(estimates, refined)``, core/ident/refine.py)."""

    estimates: dict[str, dict[str, Any]]
    intervals: list[Interval]
    events: list[Event]
    n_samples: int
    bad_counts: dict[str, int]
    final: Estimates
    states: list[SegmenterState] | None = field(default=None, repr=False)
    refined: RefineResult | None = None

    def interval_of(self, subtask: int) -> list[tuple[int, int | None]]:
        """(start_ns, end_ns) runs of one subtask (1-based)."""
        return [(i.start_ns, i.end_ns) for i in self.intervals if i.subtask == subtask]

    def to_dict(self) -> dict[str, Any]:
        return {
            "estimates": self.estimates,
            "intervals": [i.to_dict() for i in self.intervals],
            "events": [e.to_dict() for e in self.events],
            "n_samples": self.n_samples,
            "bad_input": dict(self.bad_counts),
        }


def identify(
    samples: Iterable[Sample],
    task: TaskDecomposition | None = None,
    config: SegmenterConfig | None = None,
    keep_states: bool = False,
    refine: RefineConfig | None = None,
) -> IdentifyResult:
    """Segment a whole stream and estimate the properties (paper §III-A, offline).

    Parameters
    ----------
    samples : the 50 Hz samples, in order.
    task, config : the segmenter's (None: the packaged task, defaults).
    keep_states : keep every sample's ``SegmenterState`` (with the hypothesis records).
    refine : run the joint refinement over the accepted samples (``refined``) from the
        segmenter's recorder (``Segmenter.refiner``), which also anchors with it.
    """
    seg = Segmenter(task, config, details=keep_states, refine=refine)
    rec = seg.refiner if refine is not None else None  # the segmenter records every sample
    states: list[SegmenterState] | None = [] if keep_states else None
    per_state = keep_states
    events: list[Event] = []
    n = 0
    for sample in samples:
        n += 1
        if per_state:
            st = seg.update(sample)
            new = st.events
            if states is not None:
                states.append(st)
        else:
            new = seg.step(sample)  # the same decisions as update(), no state built
        if new:
            events.extend(new)
    events.extend(seg.flush())  # a sample the outlier check held at the end
    est = seg.estimates()
    intervals = seg.intervals()
    refined = rec.result(intervals, seg.refine_start) if rec is not None else None
    return IdentifyResult(est.to_dict(), intervals, events, n, seg.bad_counts, est, states, refined)

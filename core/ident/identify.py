"""Offline identification: the live segmenter run over an iterable of samples.

``identify(samples, task=None, config=None, keep_states=False) -> IdentifyResult`` — replay and
reports use exactly the code the live service runs (core/segmenter.py).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from propid.core.ident.config import SegmenterConfig
from propid.core.ident.estimator import Estimates
from propid.core.ident.segmenter import Event, Interval, Segmenter, SegmenterState
from propid.core.model.task import TaskDecomposition


@dataclass
class IdentifyResult:
    """Estimates ``{KEY: {"value", "std", ...}}`` (SI), subtask intervals, events, bad-input
    counts, and the per-sample states when asked for."""

    estimates: dict[str, dict[str, Any]]
    intervals: list[Interval]
    events: list[Event]
    n_samples: int
    bad_counts: dict[str, int]
    final: Estimates
    states: list[SegmenterState] | None = field(default=None, repr=False)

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
    samples: Iterable[Any],
    task: TaskDecomposition | None = None,
    config: SegmenterConfig | None = None,
    keep_states: bool = False,
) -> IdentifyResult:
    """Segment a whole stream and estimate the properties (paper §III-A, offline)."""
    seg = Segmenter(task, config, details=keep_states)
    events: list[Event] = []
    states: list[SegmenterState] | None = [] if keep_states else None
    n = 0
    if states is not None:
        update = seg.update
        for sample in samples:
            st = update(sample)
            n += 1
            if st.events:
                events.extend(st.events)
            states.append(st)
    else:  # the same decisions as update(), without building each state
        for sample in samples:
            events.extend(seg.step(sample))
            n += 1
    est = seg.estimates()
    return IdentifyResult(est.to_dict(), seg.intervals(), events, n, seg.bad_counts, est, states)

"""The segmenter's timeline: the subtask intervals so far and the current sample's events."""

from __future__ import annotations

from collections.abc import Sequence

from propid.core.ident.records import Event, Interval
from propid.core.model.task import SubtaskSpec


class Timeline:
    """Intervals of the stream (the current one open) and the events of the latest sample.

    Parameters
    ----------
    subtasks
        The task's subtasks (0-based indices below; events and intervals carry 1-based
        ``SubtaskSpec.index``).
    """

    def __init__(self, subtasks: Sequence[SubtaskSpec]) -> None:
        self._subs = subtasks
        self.intervals: list[Interval] = []
        #: Events of the latest sample (a new list for every sample).
        self.events: list[Event] = []

    def new_sample(self, stamp: int, attempt: int) -> None:
        """A good sample: its events start empty; the first one opens the first interval."""
        self.events = []
        if not self.intervals:
            self.open(0, stamp, attempt)

    def emit(
        self, kind: str, idx: int, stamp: int, detected: int, attempt: int, reason: str = ""
    ) -> None:
        name = self._subs[idx].name
        self.events.append(Event(kind, idx + 1, name, stamp, detected, attempt, reason))

    def open(self, idx: int, start_ns: int, attempt: int) -> None:
        """Subtask ``idx`` begins at ``start_ns``."""
        spec = self._subs[idx]
        self.intervals.append(Interval(spec.index, spec.name, start_ns, None, attempt))

    def close(self, end_ns: int, data_end_ns: int) -> None:
        """The current interval ends at ``end_ns``; its data count up to ``data_end_ns``."""
        if self.intervals:
            self.intervals[-1].end_ns = end_ns
            self.intervals[-1].data_end_ns = data_end_ns

    def set_attempt(self, attempt: int) -> None:
        """The current interval belongs to attempt ``attempt`` (a retry began)."""
        self.intervals[-1].attempt = attempt

"""Trial splitting: one stream of 50 Hz samples → one trial after another.

The controller leaves at least 1 s of source time between trials (services/controller.py),
so a forward jump of the sample stamp by more than ``gap_ns`` starts a new trial. The live
segmenter service and ``propid identify`` split with the same :class:`TrialSplitter`, so an
archive of several trials gives per-trial results identical to the live run's.

A stamp not later than the last one (out of order, duplicated) never starts a trial and does
not move the reference: the segmenter rejects it as bad input. The first sample starts trial 0.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

from .errors import ConfigError

#: Default gap (ns) that separates trials: half the controller's minimum pause of 1 s.
DEFAULT_GAP_NS = 500_000_000


class TrialSplitter:
    """Stepped: ``update(sample) -> bool``, True when ``sample`` starts a new trial (the first
    sample, or one more than ``gap_ns`` after the latest stamp). ``trial`` is the index (0-based)
    of the current trial, -1 before any sample."""

    def __init__(self, gap_ns: int = DEFAULT_GAP_NS) -> None:
        if not isinstance(gap_ns, int) or isinstance(gap_ns, bool) or gap_ns <= 0:
            raise ConfigError("trial_gap", "a positive integer (ns)", gap_ns)
        self.gap_ns = gap_ns
        self.reset()

    def reset(self) -> None:
        self.trial = -1
        self._last: int | None = None

    def update(self, sample: Any) -> bool:
        stamp = getattr(sample, "stamp_ns", None)
        if not isinstance(stamp, int) or isinstance(stamp, bool):
            return False  # bad input: the segmenter counts it
        if self._last is None or stamp - self._last > self.gap_ns:
            self._last = stamp
            self.trial += 1
            return True
        if stamp > self._last:
            self._last = stamp
        return False


def split_trials(samples: Iterable[Any], gap_ns: int = DEFAULT_GAP_NS) -> Iterator[list[Any]]:
    """The samples grouped by trial (lists, in order), split as :class:`TrialSplitter` does.
    A sample with an unusable stamp stays in the current trial (or the first)."""
    splitter = TrialSplitter(gap_ns)
    current: list[Any] = []
    for s in samples:
        if splitter.update(s) and current:
            yield current
            current = []
        current.append(s)
    if current:
        yield current

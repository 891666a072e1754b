"""Trial splitting: one stream of 50 Hz samples → one trial after another.

The controller leaves at least 1 s of source time between trials (services/controller.py),
so a forward jump of the sample stamp by more than ``gap_ns`` starts a new trial. The live
segmenter service and ``propid identify`` split with the same :class:`TrialSplitter`, so an
archive of several trials gives per-trial results identical to the live run's.

A stamp not later than the last one (out of order, duplicated) does not move the reference: the
segmenter rejects it as bad input. The one exception is a restarted source (a controller
restarted while the segmenter runs starts its clock again): a jump back by more than ``gap_ns``
followed by ``resync`` samples that continue one another (each later than the one before, by at
most ``gap_ns``) starts a new trial at the last of them; the ``resync − 1`` before it were
rejected as earlier stamps. The first sample starts trial 0.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any

from propid.core.errors import ConfigError

#: Default gap (ns) that separates trials: half the controller's minimum pause of 1 s.
DEFAULT_GAP_NS = 500_000_000


class TrialSplitter:
    """Stepped: ``update(sample) -> bool``, True when ``sample`` starts a new trial (the first
    sample, or one more than ``gap_ns`` after the latest stamp). ``trial`` is the index (0-based)
    of the current trial, -1 before any sample."""

    def __init__(self, gap_ns: int = DEFAULT_GAP_NS, resync: int = 3) -> None:
        if not isinstance(gap_ns, int) or isinstance(gap_ns, bool) or gap_ns <= 0:
            raise ConfigError("trial_gap", "a positive integer (ns)", gap_ns)
        if not isinstance(resync, int) or isinstance(resync, bool) or resync < 1:
            raise ConfigError("trial_resync", "an integer >= 1 (samples)", resync)
        self.gap_ns = gap_ns
        self.resync = resync
        self.reset()

    def reset(self) -> None:
        self.trial = -1
        self._last: int | None = None
        self._cand_last: int | None = None  # last stamp of a run after a big backward jump
        self._cand_n = 0

    def _restarted(self, stamp: int, last: int) -> bool:
        """Track a run of samples far behind ``last``; True once it is ``resync`` long."""
        c = self._cand_last
        if c is not None and c < stamp <= c + self.gap_ns:
            self._cand_n += 1
        elif stamp < last - self.gap_ns:
            self._cand_n = 1
        else:
            self._cand_last, self._cand_n = None, 0
            return False
        self._cand_last = stamp
        return self._cand_n >= self.resync

    def update(self, sample: Any) -> bool:
        stamp = getattr(sample, "stamp_ns", None)
        if not isinstance(stamp, int) or isinstance(stamp, bool):
            return False  # bad input: the segmenter counts it
        last = self._last
        if (
            last is None
            or stamp - last > self.gap_ns
            or (stamp <= last and self._restarted(stamp, last))
        ):
            self._last = stamp
            self._cand_last, self._cand_n = None, 0
            self.trial += 1
            return True
        if stamp > last:
            self._last = stamp
            self._cand_last, self._cand_n = None, 0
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

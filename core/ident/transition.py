"""The next subtask's test: when a transition may be decided (paper §III-A steps 3–4).

Only two hypotheses are tested: the current subtask's and the next one's. The next one is
built once the current subtask has ``min_accepted`` committed samples (this attempt and
earlier ones), or has stopped passing with all it accepted committed, with the current
estimates substituted (step 6), and rebuilt when that count doubles. It is fed only while
it could trigger — while its window cannot overlap the last accepted window of the current
subtask, where both explain the data and the current one is kept, unless the next subtask
merely adds contacts to the current one — and otherwise rebuilt from the buffered window
when it matters again. Its first accepted window is the transition.
"""

from __future__ import annotations

from collections.abc import Callable

from propid.core.ident.commit import CommitQueue
from propid.core.ident.hypothesis import Hypothesis, HypothesisBuilder
from propid.core.ident.inputs import Pose
from propid.core.model.task import SubtaskSpec


class NextSubtask:
    """The next subtask's hypothesis and when to feed, rebuild or trust it.

    Parameters
    ----------
    builder
        Builds hypotheses from the buffered window.
    queue
        The current subtask's commit queue (its committed count).
    min_accepted
        Committed samples before the current estimate may be substituted.
    """

    def __init__(self, builder: HypothesisBuilder, queue: CommitQueue, min_accepted: int) -> None:
        self._build = builder
        self._queue = queue
        self._min_accepted = min_accepted
        self.clear()

    def clear(self) -> None:
        """A subtask was entered: nothing built yet."""
        self.hyp: Hypothesis | None = None
        #: Not fed since it was built: rebuild before use.
        self.stale = False
        #: Committed count at which it could not be built (some value still unknown).
        self.fail_n = 0

    def ready(self, earlier: int, settled: bool = False) -> bool:
        """The current subtask has enough committed samples, with ``earlier`` attempts'
        ones, to substitute its estimates. ``settled``: its windows have stopped passing
        with the force on and what it accepted is committed, so it will have no more: then
        any count will do (a phase shorter than ``min_accepted`` plus the lag would
        otherwise leave the next subtask untested for good)."""
        q = self._queue
        if not q.accumulators:
            return True
        n = earlier + q.committed
        return (settled or n >= self._min_accepted) and n >= 2 * self.fail_n

    def needs_refresh(self) -> bool:
        """The committed count doubled since the hypothesis was built."""
        hn, q = self.hyp, self._queue
        return hn is not None and bool(q.accumulators) and q.committed >= 2 * max(hn.ready_n, 1)

    def test(
        self,
        spec: SubtaskSpec | None,
        known: Callable[[], dict[str, float]],
        pose: Pose,
        on_run: int,
    ) -> bool:
        """Feed this sample (or rebuild from the buffered window); True when the next
        subtask ``spec`` (None: there is no next contact subtask) passes."""
        hn = self.hyp
        refresh = self.needs_refresh()
        if hn is None or self.stale or refresh:
            self._rebuild(spec, known, hn is not None and not refresh, on_run)
            self.stale = False
            return self.hyp is not None and self.hyp.accepted
        return hn.update(*pose[:5]) and on_run >= self._build.config.window

    def _rebuild(
        self,
        spec: SubtaskSpec | None,
        known: Callable[[], dict[str, float]],
        reuse: bool,
        on_run: int,
    ) -> None:
        """``reuse`` keeps the substituted values of the stale hypothesis (they are
        refreshed only as the committed count doubles)."""
        if spec is None:
            self.hyp = None
            return
        old = self.hyp
        values = old.known if reuse and old is not None else known()
        if not self._build.can_build(spec, values):
            self.hyp = None
            accs = self._queue.accumulators
            self.fail_n = max(1, min((a.n for _, a in accs), default=10**9))
            return
        ready_n = old.ready_n if reuse and old is not None else self._queue.committed
        fed = old if not self.stale else None  # its tests' windows are current
        self.hyp = self._build.following(spec, values, fed, ready_n, on_run)

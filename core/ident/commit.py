"""The commit queue: accepted samples wait ``commit_lag`` samples before they enter the
current subtask's estimators (paper §III-A step 5).

A window that passes its test marks its new samples; they are committed — each as one row
[φ | τ, ∂τ/∂q] at the subtask's entry values q0 (core/ident/estimator.py) — once they are
``commit_lag`` samples old, unless a transition claims them first. When the current
subtask's windows stop passing, the newest ``guard`` samples of its last accepted window are
dropped: a window straddling a contact change can pass with a few samples of the other state
(the tests bound the window's sum, not each sample), and a transition may be decided later
than the lag. If they stop with the contact force on, the rest is committed at once
(:meth:`CommitQueue.settle`): a transition decided later would keep it.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence

from propid.core.ident.estimator import LSAccumulator
from propid.core.ident.history import SampleHistory
from propid.core.ident.inputs import Pose
from propid.core.model.regressors import ContactModel

#: A subtask's estimators: one accumulator per fitted contact, with its contact model.
Accumulators = Sequence[tuple[ContactModel, LSAccumulator]]


class CommitQueue:
    """Marked samples waiting to be committed to the current subtask's accumulators.

    Parameters
    ----------
    history
        The held samples (marked samples are read from it).
    lag
        Samples a marked sample waits before it is committed (``commit_lag``).
    guard
        Samples left out of both subtasks at a boundary (``boundary_guard``).
    """

    def __init__(self, history: SampleHistory, lag: int, guard: int) -> None:
        self._history = history
        self.lag = lag
        self.guard = guard
        self.begin([], 0)

    def begin(self, accumulators: Accumulators, entry_k: int) -> None:
        """A subtask starts: its accumulators, and the first sample it may mark."""
        self.accumulators = list(accumulators)
        self._rows: list[tuple[Callable[..., tuple[float, ...]], LSAccumulator]] = []
        for m, acc in self.accumulators:
            assert m.commit_at is not None, f"{m} has no commit rows"
            self._rows.append((m.commit_at(acc.q0), acc))
        self._pending: deque[tuple[int, Pose]] = deque()
        self.entry_k = entry_k
        self.last_marked = entry_k - 1
        self.last_accepted = -1  # index of the latest sample whose window passed
        #: The windows stopped passing with the force on and what a transition decided
        #: from here keeps is committed (:meth:`settle`); cleared by the next accepted one.
        self.settled = False

    @property
    def committed(self) -> int:
        """Samples committed to the current subtask (every accumulator gets the same)."""
        return self.accumulators[0][1].n if self.accumulators else 0

    def accept(self, k: int) -> None:
        """The window ending at sample ``k`` passed: mark its samples not yet marked."""
        self.mark(k - self._history.window_size + 1, k)
        self.last_accepted = k
        self.settled = False

    def mark(self, first: int, k: int) -> None:
        """Queue samples ``first`` … ``k`` (none before the entry or already queued)."""
        lo = max(self.last_marked + 1, first, self.entry_k)
        for j in range(lo, k + 1):
            self._pending.append((j, self._history.pose(j)))
        self.last_marked = k

    def trim_run_end(self) -> None:
        """The windows just stopped passing: drop the newest ``guard`` samples of the last
        accepted window from the queue (module docstring)."""
        lo = self.last_accepted - self.guard + 1
        pend = self._pending
        while pend and pend[-1][0] >= lo:
            pend.pop()

    def commit_due(self, k: int) -> bool:
        """Commit the samples at least ``lag`` older than sample ``k``; whether any were."""
        return self._commit_any(k - self.lag)

    def settle(self, upto: int) -> bool:
        """The windows stopped passing with the contact force on: commit the queued samples
        up to ``upto`` now rather than after the lag; whether any were.

        ``upto`` is the last accepted sample less the guard (and less the overlap the next
        subtask's window may take): any transition decided from here commits those samples
        anyway (:meth:`flush` at its first window's start less the guard), so waiting only
        delays the next subtask's test (core/ident/transition.py)."""
        self.settled = True
        return self._commit_any(upto)

    def _commit_any(self, upto: int) -> bool:
        """:meth:`commit` up to ``upto``; whether any sample was."""
        if not (self._pending and self._pending[0][0] <= upto):
            return False
        self.commit(upto)
        return True

    @property
    def waiting(self) -> bool:
        """Samples are queued."""
        return bool(self._pending)

    def commit(self, upto: int) -> None:
        """Add queued samples with index ≤ ``upto`` to the accumulators."""
        pend = self._pending
        while pend and pend[0][0] <= upto:
            x, y, c, s, th, _ = pend.popleft()[1]
            for row, acc in self._rows:
                acc.add_row(row(x, y, c, s, th))  # [φ | τ, ∂τ/∂q] at the entry's q0

    def flush(self, data_k: int) -> None:
        """At a subtask exit: commit queued samples before ``data_k`` less the guard, drop
        the rest."""
        self.commit(data_k - self.guard - 1)
        self._pending.clear()

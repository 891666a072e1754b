"""The commit queue and the next subtask's readiness: what a failing current subtask commits
at once, and when the next hypothesis may be built from it (core/ident/commit.py,
core/ident/transition.py)."""

from __future__ import annotations

from propid.core.ident.commit import CommitQueue
from propid.core.ident.estimator import LSAccumulator
from propid.core.ident.history import SampleHistory
from propid.core.ident.transition import NextSubtask
from propid.core.model.properties import Contact
from propid.core.model.regressors import MODELS

_W, _LAG, _GUARD = 30, 60, 15


def _queue(n: int) -> CommitQueue:
    """A queue over ``n`` samples on the table line y = −0.08 m, every window accepted."""
    hist = SampleHistory(_W, 4 * _W, 0.05)
    q = CommitQueue(hist, _LAG, _GUARD)
    m = MODELS[Contact.CORNER_ON_TABLE]
    q.begin([(m, LSAccumulator(m.n_params))], 0)
    for k in range(n):
        th = 0.5 + 0.05 * (k % 7)
        hist.push((0.001 * k, -0.08, 1.0, 0.0, th, k * 20_000_000), -1.0)
        if k >= _W - 1:
            q.accept(k)
        q.commit_due(k)
    return q


def test_settle_commits_what_any_later_transition_would_keep() -> None:
    q = _queue(70)  # accepted up to 69: 0 … 9 committed (lag 60), 10 … 69 waiting
    assert q.committed == 10 and q.waiting and not q.settled
    q.trim_run_end()  # the windows stop passing: the guard's 15 newest go
    assert q.settle(q.last_accepted - q.guard)
    assert q.committed == 55 and not q.waiting and q.settled  # 0 … 54, without the lag
    assert not q.settle(q.last_accepted - q.guard)  # nothing more to commit
    q.accept(70)  # it passes again: no longer settled
    assert not q.settled


def test_settle_keeps_the_samples_a_transition_may_still_claim() -> None:
    q = _queue(70)
    q.trim_run_end()
    q.settle(q.last_accepted - q.guard - 10)  # e.g. an overlap of 10 samples
    assert q.committed == 45 and q.waiting and q.settled


class _NeverBuilt:
    """A builder the readiness test never calls."""


def test_the_next_is_ready_from_a_settled_current_however_few_it_committed() -> None:
    q = _queue(50)  # nothing committed yet: the lag is 60
    nxt = NextSubtask(_NeverBuilt(), q, min_accepted=30)  # type: ignore[arg-type]
    assert q.committed == 0 and not nxt.ready(0)
    q.trim_run_end()
    q.settle(q.last_accepted - q.guard)
    assert q.committed == 35 and nxt.ready(0)  # 0 … 34 at once, not 60 samples on
    short = _queue(40)
    short.trim_run_end()
    short.settle(short.last_accepted - short.guard)
    assert 0 < short.committed < 30
    nxt = NextSubtask(_NeverBuilt(), short, min_accepted=30)  # type: ignore[arg-type]
    assert not nxt.ready(0)  # the count rule alone waits for ever
    assert nxt.ready(0, settled=True)
    nxt.fail_n = short.committed  # could not be built from these: not again until it doubles
    assert not nxt.ready(0, settled=True)

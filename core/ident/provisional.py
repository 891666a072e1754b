"""Live decisions before the full test: provisional transitions, confirmed or retracted.

The segmenter decides a transition when the next subtask's whole window passes (paper
§III-A), 0.1–1.2 s after the contact changed. This fast path publishes a *provisional*
transition as soon as the evidence says so, from three cues (docs/segmenter.md, "Fast
path"):

- leaving: a one-sided CUSUM on the current subtask's residuals against its own estimate,
  ``g ← max(0, g + min(z, clip) − drift)`` with ``z = r²/s²`` (s² the residual's running
  in-contact variance, at least ``locate_floor²``), alarms at ``limit``: a contact that breaks
  is seen within a few samples, while an isolated outlier (one clipped z) is not enough.
  With the force still on, the task order is the prior: the next subtask is provisional;
- entering: the next subtask's hypothesis, with every property already estimated substituted
  (the current subtask's own from its window fits until they are committed: at once where
  the next subtask only adds contacts, otherwise once the subtask has a window of its own
  samples), tested over a short window of ``fast_window`` samples (σ ≤ ``fast_beta_sigma``
  for a single unknown, RMS ≤ ``fast_residual_tol`` for a residual, the spread scaled to the
  shorter window), when each of its contacts is tested by a residual or a single unknown (a
  short window fits several unknowns too easily);
- force: the raw vertical force on the contact side of the threshold for
  ``fast_force_samples`` (contact begins), or off it for ``fast_release_samples`` where a
  lift-off would be a release.

A provisional transition is *confirmed* when the full test enters that subtask, *retracted*
(an event says so) when it enters another one, when the current subtask's full test passes
again after a leaving alarm, or after ``fast_confirm_samples`` without confirmation. Estimates
use only confirmed data: the fast path changes no decision of the full tests.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence

from propid.core.ident.commit import CommitQueue
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.history import SampleHistory
from propid.core.ident.hypothesis import ContactTest, Hypothesis
from propid.core.ident.inputs import Pose
from propid.core.ident.records import Event
from propid.core.ident.store import EstimateStore
from propid.core.ident.transition import NextSubtask
from propid.core.model.properties import Contact
from propid.core.model.regressors import MODELS
from propid.core.model.task import SubtaskSpec, TaskDecomposition

#: Weight of a new in-contact r² in the running residual variance.
_VARIANCE_WEIGHT = 0.02


@dataclasses.dataclass
class _Pending:
    subtask: int  # 0-based
    stamp_ns: int  # the boundary the evidence points at
    detected_ns: int
    k: int  # sample index of the decision
    cue: str  # "leaving" | "entering" | "force"


class FastPath:
    """Provisional transitions beside the segmenter's full tests (module docstring).

    Parameters
    ----------
    task, config
        The segmenter's.
    history, queue, following, store
        The segmenter's held samples (short windows are replayed from it), commit queue,
        next-subtask test and estimators, read only.
    adds
        Per subtask: the next one only adds contacts to it.
    """

    def __init__(
        self,
        task: TaskDecomposition,
        config: SegmenterConfig,
        history: SampleHistory,
        queue: CommitQueue,
        following: NextSubtask,
        store: EstimateStore,
        adds: Sequence[bool],
    ) -> None:
        self.task = task
        self.config = config
        self.history = history
        self._queue = queue
        self._following = following
        self._store = store
        self._adds = adds
        n = config.fast_window
        scale = math.sqrt(n / config.window)
        self._short_config = dataclasses.replace(
            config,
            window=n,
            beta_sigma=config.fast_beta_sigma,
            residual_tol=config.fast_residual_tol,
            min_spread=config.min_spread * scale,
            locate_history=None,
        )
        self.reset()

    def reset(self) -> None:
        self.pending: _Pending | None = None
        self._cusum = 0.0
        self._onset = -1
        #: Running in-contact r² variance of each residual test (by contact) of the watched
        #: subtask, and the samples each has taken.
        self._variance: dict[str, float] = {}
        self._updates: dict[str, int] = {}
        self._hyp_of: Hypothesis | None = None  # the current hypothesis the CUSUM watches
        self._short: Hypothesis | None = None  # the next subtask over the short window
        self._short_n = 0  # committed samples when it was built
        self._force_run = 0
        self._release_run = 0
        self._blocked = False  # after a retraction: wait for the evidence to clear

    @property
    def subtask(self) -> int | None:
        """The provisional subtask (1-based), or None."""
        return None if self.pending is None else self.pending.subtask + 1

    def step(
        self,
        index: int,
        current: Hypothesis | None,
        fy: float,
        earlier: int,
        events: list[Event],
        attempt: int,
    ) -> list[Event]:
        """One sample after the segmenter's full tests (see :meth:`update`); ``earlier``:
        samples earlier attempts committed to the current subtask."""
        ready = self._following.ready(earlier)
        release = ready and self.task.release_after(index) is not None
        q = self._queue
        known: Callable[[], dict[str, float]] | None = None
        if ready and q.accumulators:
            known = self._store.last_known
        own = self.history.latest - q.entry_k >= self.config.window  # fits of its own samples
        if current is not None and (self._adds[index] or own):
            # the current window's fits stand in for its estimates until they are committed
            def known() -> dict[str, float]:
                values = dict(self._store.last_known())
                if not ready:
                    values.update(current.window_estimates())
                return values

        return self.update(index, current, known, q.committed, fy, release, events, attempt)

    def update(
        self,
        index: int,
        current: Hypothesis | None,
        known: Callable[[], dict[str, float]] | None,
        committed: int,
        fy: float,
        release: bool,
        events: list[Event],
        attempt: int,
    ) -> list[Event]:
        """One sample after the full tests; the provisional, confirmed and retracted events.

        Parameters
        ----------
        index
            The current (confirmed) subtask, 0-based, after this sample's transitions.
        current
            The current subtask's hypothesis (None in a contact-free subtask).
        known
            The values to substitute into the next subtask's tests; None while the current
            subtask's estimate is not ready to be substituted.
        committed
            Samples committed to the current subtask (the short test is rebuilt as they
            double, as the full one is).
        fy
            The sample's raw vertical force (N).
        release
            A lift-off now would be a release (nothing left to estimate before it).
        events
            This sample's confirmed events (an ``enter`` confirms or retracts).
        attempt
            The attempt number, for the events.
        """
        k = self.history.latest
        stamp = self.history.stamp(k)
        out: list[Event] = []
        entered = [e for e in events if e.kind == "enter"]
        if entered:
            self._settle(entered[-1], stamp, attempt, out)
            self._cusum, self._onset = 0.0, -1
            self._variance, self._updates = {}, {}
            self._short = None
            self._blocked = False
        cue = self._evidence(index, current, known, committed, fy, release)
        if self.pending is not None:
            if self._stale(k, current):
                self._emit(out, "retracted", self.pending, stamp, attempt, "not confirmed")
                self.pending = None
                self._blocked = True
        elif cue is not None and not self._blocked:
            target, onset, kind = cue
            self.pending = _Pending(target, self.history.stamp(onset), stamp, k, kind)
            self._emit(out, "provisional", self.pending, stamp, attempt, kind)
        elif cue is None:
            self._blocked = False
        return out

    # -- evidence ------------------------------------------------------------------------

    def _evidence(
        self,
        index: int,
        current: Hypothesis | None,
        known: Callable[[], dict[str, float]] | None,
        committed: int,
        fy: float,
        release: bool,
    ) -> tuple[int, int, str] | None:
        """(provisional subtask, onset sample, cue) when a cue fires this sample."""
        cfg, k, task = self.config, self.history.latest, self.task
        below = fy < cfg.force_threshold
        self._force_run = self._force_run + 1 if below else 0
        self._release_run = 0 if below else self._release_run + 1
        if not task.contactful[index]:
            if self._force_run < cfg.fast_force_samples:
                return None
            nxt = task.next_contact_subtask(index)
            target = nxt if nxt is not None else task.first_contact_subtask()
            return target, k - self._force_run + 1, "force"
        after = task.release_after(index) if release else None
        if after is not None and self._release_run >= cfg.fast_release_samples:
            return after, k - self._release_run + 1, "force"
        following = index + 1
        if known is None or following >= len(task.subtasks):
            return None
        if not task.contactful[following]:
            return None
        spec = task.subtasks[following]
        if self._leaving(current):
            return following, self._onset, "leaving"
        short = self._short_test(spec, known, committed)
        if short is not None and short.accepted and not _drifting(short, cfg.fast_beta_sigma):
            return following, max(k - cfg.fast_window + 1, 0), "entering"
        return None

    def _leaving(self, current: Hypothesis | None) -> bool:
        """The CUSUM of the current subtask's residual tests alarms."""
        if current is None:
            return False
        if self._hyp_of is None or current.spec is not self._hyp_of.spec:
            self._cusum, self._onset = 0.0, -1
            self._variance, self._updates = {}, {}
        # a rebuilt hypothesis of the same subtask (its estimate refreshed) keeps the
        # CUSUM and each contact's variance: its window may already hold the change
        self._hyp_of = current
        # a test is watched from its first passing window (its variance is learnt in contact)
        tests = [
            t
            for t in current.gates
            if t.res is not None and t.n >= t.window and (t.ok or t.contact in self._variance)
        ]
        if not tests:
            return False
        cfg = self.config
        z = max(self._z(t) for t in tests)
        g = self._cusum + min(z, cfg.fast_cusum_clip) - cfg.fast_cusum_drift
        if g <= 0.0:
            self._cusum, self._onset = 0.0, -1
            return False
        if self._onset < 0:
            self._onset = self.history.latest
        self._cusum = g
        return g >= cfg.fast_cusum_limit

    def _z(self, t: ContactTest) -> float:
        """This sample's r² over the test's running in-contact variance (updated by the
        samples that look in contact)."""
        floor = self.config.locate_floor**2
        v = self._variance.get(t.contact)
        n = self._updates.get(t.contact, 0)
        if v is None:
            v = max(t.ss / t.window, floor)
        z = t.last_r2 / v
        if z < self.config.fast_cusum_drift:  # a running mean at first, then exponential
            v = max(v + max(1.0 / (n + 2), _VARIANCE_WEIGHT) * (t.last_r2 - v), floor)
            self._updates[t.contact] = n + 1
        self._variance[t.contact] = v
        return z

    def _short_test(
        self,
        spec: SubtaskSpec,
        known: Callable[[], dict[str, float]],
        committed: int,
    ) -> Hypothesis | None:
        """The next subtask's hypothesis over the short window, fed every sample; rebuilt
        from the buffered samples with fresh substituted values as the committed count
        doubles (None while a value it needs is unknown, or when a contact of it has
        several unknowns: a short window fits those too easily)."""
        if not _short_testable(spec):
            return None
        hyp = self._short
        if hyp is None or hyp.spec is not spec or committed >= 2 * max(self._short_n, 1):
            values = known()
            needs = {k for c in spec.contacts for k in _needs(spec, c)}
            if not needs <= values.keys():
                self._short = None
                return None
            hyp = Hypothesis(spec, values, self._short_config, self.history.spread2)
            pts = self.history.poses(self.history.oldest(self.config.fast_window))
            hyp.accepted = hyp.replay(pts) if pts else False
            self._short, self._short_n = hyp, committed
            return hyp
        pose: Pose = self.history.pose(self.history.latest)
        hyp.update(*pose[:5])
        return hyp

    # -- pending -------------------------------------------------------------------------

    def _stale(self, k: int, current: Hypothesis | None) -> bool:
        """The pending provisional is to be retracted: not confirmed in time, or (after a
        leaving alarm) the current subtask's full test passes again a window later."""
        p = self.pending
        assert p is not None
        if k - p.k >= self.config.fast_confirm_samples:
            return True
        return (
            p.cue == "leaving"
            and current is not None
            and current.accepted
            and k - p.k >= self.config.window
        )

    def _settle(self, enter: Event, stamp: int, attempt: int, out: list[Event]) -> None:
        """The full tests entered a subtask: confirm or retract the pending provisional."""
        p = self.pending
        if p is None:
            return
        if p.subtask == enter.subtask - 1:
            self._emit(out, "confirmed", p, stamp, attempt, p.cue)
        else:
            self._emit(out, "retracted", p, stamp, attempt, f"entered {enter.name}")
        self.pending = None

    def _emit(
        self, out: list[Event], kind: str, p: _Pending, stamp: int, attempt: int, reason: str
    ) -> None:
        name = self.task.subtasks[p.subtask].name
        detected = p.detected_ns if kind == "provisional" else stamp
        out.append(Event(kind, p.subtask + 1, name, p.stamp_ns, detected, attempt, reason))


def _needs(spec: SubtaskSpec, contact: Contact) -> tuple[str, ...]:
    """The properties a contact's test in ``spec`` substitutes."""
    m = MODELS[contact]
    return m.needs if contact in spec.fitted else m.residual_needs


def _short_testable(spec: SubtaskSpec) -> bool:
    """Every contact of ``spec`` is tested by a residual or a single unknown."""
    return all(c not in spec.fitted or MODELS[c].n_params == 1 for c in spec.contacts)


def _drifting(hyp: Hypothesis, tol: float) -> bool:
    """A single unknown of ``hyp`` trends over its short window by more than ``tol`` (m,
    the least-squares line's rise from the first sample to the last): a contact still
    sliding in (the lowest corner descending along the wall in 2-contact insertion) keeps
    its σ within a few samples' noise, a contact that holds does not trend."""
    for t in hyp.tests:
        if t.kind != "single" or t.wls is None:
            continue
        v = t.wls.taus()
        n = len(v)
        if n < 3:
            continue
        mid = 0.5 * (n - 1)
        sxx = sum((i - mid) ** 2 for i in range(n))
        slope = sum((i - mid) * x for i, x in enumerate(v)) / sxx
        if abs(slope) * (n - 1) > tol:
            return True
    return False

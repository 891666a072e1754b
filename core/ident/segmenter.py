"""The stepped segmenter: paper §III-A steps 1–6 over a 50 Hz sample stream.

``Segmenter(task, config).update(sample) -> SegmenterState``, one call per sample; ``step``
makes the same decisions without building the state (the offline path). The segmenter is a
state machine over small parts, each with its own module:

- core/ident/inputs.py: bad input skipped and counted; the arm-compliance correction;
- core/ident/history.py: the held samples and the window's spread;
- core/ident/hypothesis.py: the window tests of the current and the next subtask;
- core/ident/commit.py: accepted samples committed to the estimators after a lag;
- core/ident/boundary.py: boundaries located in hindsight;
- core/ident/store.py: the estimators of every subtask and attempt, pooling, substitution.

docs/segmenter.md describes the transitions (force gate, next-subtask test, lift-off and
retries, cycles) and why each rule is there.
"""

from __future__ import annotations

from propid.core.ident.acceptance import ForceGate
from propid.core.ident.boundary import BoundaryLocator
from propid.core.ident.commit import CommitQueue
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.estimator import Estimates
from propid.core.ident.history import SampleHistory
from propid.core.ident.hypothesis import ContactTest, Hypothesis
from propid.core.ident.inputs import InputCheck, Pose
from propid.core.ident.records import Event, Interval, SegmenterState, TestRecord
from propid.core.ident.store import EstimateStore
from propid.core.model.regressors import MODELS, clearance
from propid.core.model.task import SubtaskSpec, TaskDecomposition, load_task
from propid.core.stream.sample import Sample

__all__ = ["Event", "Interval", "Segmenter", "SegmenterState"]


def _inverse(stiffness: float | None) -> float | None:
    return 1.0 / stiffness if stiffness is not None else None


class Segmenter:
    """Stepped segmenter and estimator: ``reset()``, ``update(sample)``, ``step(sample)``,
    ``estimates()``, ``intervals()``.

    Parameters
    ----------
    task
        The subtask decomposition (None: the packaged peg-in-hole task).
    config
        Thresholds (None: the defaults, the paper's values where it gives one).
    details
        Report every hypothesis' tests in the states (the live default); ``False`` leaves
        them out — the same decisions, less work.
    """

    def __init__(
        self,
        task: TaskDecomposition | None = None,
        config: SegmenterConfig | None = None,
        details: bool = True,
    ) -> None:
        self.details = details
        self.task = task if task is not None else load_task(None)
        self.config = config if config is not None else SegmenterConfig()
        self._subs = self.task.subtasks
        # The next subtask only adds contacts to this one: its data also fit this hypothesis,
        # so the transition need not wait for this one's windows to fail.
        self._adds = [
            i + 1 < len(self._subs)
            and bool(sp.contacts)
            and set(sp.contacts) <= set(self._subs[i + 1].contacts)
            for i, sp in enumerate(self._subs)
        ]
        self._needs: dict[int, tuple[str, ...]] = {}
        self.reset()

    def reset(self) -> None:
        """Forget everything: a new stream."""
        cfg = self.config
        w = self._w = cfg.window
        self._input = InputCheck(
            _inverse(cfg.arm_stiffness_n_per_m), _inverse(cfg.arm_stiffness_nm_per_rad)
        )
        self._gate = ForceGate(cfg.force_cutoff_hz, cfg.sample_period_s, cfg.force_threshold)
        depth = cfg.locate_history if cfg.locate_history is not None else 4 * w
        self._history = SampleHistory(w, depth, cfg.spread_lever)
        self._locator = BoundaryLocator(cfg, self._history, depth)
        self._queue = CommitQueue(self._history)
        self._store = EstimateStore(self.task, cfg)
        self._lag = cfg.commit_lag if cfg.commit_lag is not None else 2 * w
        self._guard = cfg.boundary_guard if cfg.boundary_guard is not None else w // 2
        self._index = 0  # the current subtask, 0-based
        self._attempt = 1
        self._retrying = False  # an attempt after a lift-off (not a new cycle)
        self._current: Hypothesis | None = None
        self._next: Hypothesis | None = None
        self._next_stale = False  # the next hypothesis was not fed: rebuild before use
        self._next_fail_n = 0  # committed count at which the next could not be built
        self._earlier_n = 0  # samples earlier attempts committed to the current subtask
        self._start_k = 0  # index of the current subtask's first sample
        self._on_run = 0  # consecutive samples with the force gate on
        self._off_run = 0  # … and off
        self._est: Estimates | None = None
        self._intervals: list[Interval] = []
        self._events: list[Event] = []
        self._seq = 0

    # -- public --------------------------------------------------------------------------

    def estimates(self) -> Estimates:
        """The combined property estimates (SI) with std, over all accepted samples."""
        if self._est is None:
            self._est = self._store.estimates()
        return self._est

    def intervals(self) -> list[Interval]:
        """Subtask runs so far (the current one with end_ns None)."""
        return list(self._intervals)

    @property
    def subtask(self) -> int:
        """Current subtask, 1-based."""
        return self._index + 1

    @property
    def bad_counts(self) -> dict[str, int]:
        """Bad-input counts by reason since reset."""
        return dict(self._input.counts)

    def update(self, sample: Sample) -> SegmenterState:
        """Process one 50 Hz sample; never raises on data (bad samples are skipped and
        counted, the state says why)."""
        out = self._process(sample)
        if isinstance(out, str):
            return self._skipped(out)
        assert self._input.last_stamp is not None
        return self._state(self._input.last_stamp, out)

    def step(self, sample: Sample) -> list[Event]:
        """``update`` without building the state: the same decisions; this sample's events
        (:attr:`bad_counts` has the bad-input counts)."""
        self._process(sample)
        return self._events

    # -- per sample ----------------------------------------------------------------------

    def _process(self, sample: Sample) -> bool | str:
        """One sample: whether the estimates changed, or why it was skipped."""
        self._events = []
        admitted = self._input.admit(sample)
        if isinstance(admitted, str):
            return admitted
        pose, fy = admitted
        if not self._intervals:
            first = self._subs[0]
            self._intervals.append(Interval(first.index, first.name, pose[5], None, self._attempt))
        self._history.push(pose, fy)
        if self._gate.update(fy):
            self._on_run += 1
            self._off_run = 0
        else:
            self._on_run = 0
            self._off_run += 1
        if not self._subs[self._index].has_contact:
            changed = self._on_run > 0
            if changed:
                self._leave_free(pose[5])
        elif self._off_run >= self.config.liftoff_samples and self._lift_off(pose):
            changed = True
        else:
            changed = self._contact_step(pose)
        if changed:
            self._est = None
        return changed

    def _contact_step(self, pose: Pose) -> bool:
        """Feed the current hypothesis, commit what is due, then test the next one."""
        k, w = self._history.latest, self._w
        changed = False
        hc, queue = self._current, self._queue
        if hc is not None:
            ok = hc.update(*pose[:5]) and self._on_run >= w
            hc.accepted = ok
            if ok:
                queue.accept(k)
            elif queue.last_accepted == k - 1 and queue.waiting:
                queue.trim_run_end(self._guard)
            if queue.due(k - self._lag):
                self._commit(k - self._lag)
                changed = True
                n = queue.committed
                if queue.accumulators and n >= self.config.min_accepted and n >= 2 * hc.ready_n:
                    self._rebuild_current()
        return self._step_next(pose) or changed

    def _step_next(self, pose: Pose) -> bool:
        """Test the next subtask; True when it is entered. It matters only once the current
        estimate is ready, and only when its window cannot overlap the last accepted current
        window (or when the next subtask only adds contacts): otherwise it is not fed, and
        rebuilt from the buffered window when it matters again."""
        if not self._ready():
            return False
        k, w = self._history.latest, self._w
        if not (self._adds[self._index] or k - w + 1 > self._queue.last_accepted):
            self._next_stale = True
            return False
        hn = self._next
        refresh = self._needs_refresh()
        if hn is None or self._next_stale or refresh:
            self._build_next(reuse=hn is not None and not refresh)
            self._next_stale = False
            hn = self._next
            ok = hn is not None and hn.accepted
        else:
            ok = hn.update(*pose[:5]) and self._on_run >= w
        if ok and hn is not None:
            start = max(k - w + 1, self._queue.entry_k + 1)
            self._enter(hn.spec.index - 1, start, pose[5], "accepted")
            return True
        return False

    def _ready(self) -> bool:
        """The current subtask has enough committed samples (this attempt and earlier ones
        together) to substitute its estimates."""
        if not self._queue.accumulators:
            return True
        n = self._earlier_n + self._queue.committed
        return n >= self.config.min_accepted and n >= 2 * self._next_fail_n

    def _needs_refresh(self) -> bool:
        """The committed count doubled since the next hypothesis was built."""
        hn = self._next
        return (
            hn is not None
            and bool(self._queue.accumulators)
            and self._queue.committed >= 2 * max(hn.ready_n, 1)
        )

    def _commit(self, upto: int) -> None:
        self._queue.commit(upto)
        self._invalidate()

    def _invalidate(self) -> None:
        self._est = None
        self._store.invalidate()

    # -- hypotheses ----------------------------------------------------------------------

    def _known(self) -> dict[str, float]:
        """Property values for substitution, of the subtasks up to the next one (all that
        the current and next hypotheses use)."""
        upto = self._subs[self._index].index + 1
        return self._store.known((self._index, self._attempt), upto)

    def _needs_known(self, spec: SubtaskSpec, known: dict[str, float]) -> bool:
        """Every property the subtask's hypothesis substitutes is known."""
        needs = self._needs.get(spec.index)
        if needs is None:
            union: set[str] = set()
            for cc in spec.contacts:
                m = MODELS[cc]
                union |= set(m.needs if cc in spec.fitted else m.residual_needs)
            needs = self._needs[spec.index] = tuple(sorted(union))
        return all(k in known for k in needs)

    def _build_next(self, reuse: bool = False) -> None:
        """(Re)build the next hypothesis from the buffered window; ``reuse`` keeps the
        substituted values of the stale one (refreshed only as the committed count doubles);
        tests whose substituted values did not change keep their windows."""
        nxt = self._index + 1
        if nxt >= len(self._subs) or not self._subs[nxt].has_contact:
            self._next = None
            return
        spec, old = self._subs[nxt], self._next
        known = old.known if reuse and old is not None else self._known()
        if not self._needs_known(spec, known):
            self._next = None
            self._next_fail_n = max(
                1, min((a.n for _, a in self._queue.accumulators), default=10**9)
            )
            return
        hyp = Hypothesis(spec, known, self.config, self._history.spread2)
        hyp.ready_n = old.ready_n if reuse and old is not None else self._queue.committed
        fresh = hyp.tests
        if old is not None and not self._next_stale and old.spec is spec:
            for i, (nt, ot) in enumerate(zip(hyp.tests, old.tests, strict=True)):
                if nt.kind == ot.kind and nt.q == ot.q:
                    hyp.tests[i] = ot
            hyp.index()
            fresh = [t for t in hyp.tests if t not in old.tests]
        self._next = self._replayed(hyp, fresh)

    def _rebuild_current(self) -> None:
        """The current hypothesis with a consistency test against its own committed
        estimate, rebuilt whenever the committed count doubles: windows that fit the
        contact's model only by other parameters (another constraint's smooth motion) are
        no longer accepted. Only the new tests need the buffered window."""
        hc = self._current
        assert hc is not None
        keep = [t for t in hc.tests if t.kind != "consistency"]
        hyp = Hypothesis(
            hc.spec,
            hc.known,
            self.config,
            self._history.spread2,
            consistency=self._known(),
            details=self.details,
            reuse=keep,
        )
        hyp.ready_n = self._queue.committed
        self._current = self._replayed(hyp, [t for t in hyp.tests if t.kind == "consistency"])

    def _replayed(self, hyp: Hypothesis, fresh: list[ContactTest]) -> Hypothesis:
        """``hyp`` after its ``fresh`` tests were fed the buffered window."""
        pts = self._history.window()
        for t in fresh:
            t.replay(pts)
        hyp.accepted = all(t.ok for t in hyp.gates) and self._on_run >= self._w
        return hyp

    # -- transitions ---------------------------------------------------------------------

    def _emit(self, kind: str, idx: int, stamp: int, detected: int, reason: str = "") -> None:
        name = self._subs[idx].name
        self._events.append(Event(kind, idx + 1, name, stamp, detected, self._attempt, reason))

    def _located_contact(self, start_k: int) -> int:
        """Boundary of an accepted transition: only the contacts the new subtask adds mark
        where it begins (one that carries over says nothing, and its residual level may
        drift through both)."""
        hn = self._next
        tests = None
        if hn is not None:
            old = {c.value for c in self._subs[self._index].contacts}
            tests = [t for t in hn.gates if t.contact not in old] or hn.gates
        first = max(self._start_k + 1, self._queue.entry_k + 1)
        return self._locator.contact(start_k, first, tests)

    def _located_force(self, start_k: int, on: bool) -> int:
        """Boundary of a force-gated transition."""
        return self._locator.force(start_k, self._start_k + 1, on)

    def _enter(self, new: int, start_k: int, detected: int, reason: str) -> None:
        """Leave the current subtask at sample ``start_k`` (an ``accepted`` transition is
        located first) and enter ``new`` there."""
        base = self._locator.base()
        # The old subtask's samples count up to ``data_k`` less the guard: for an accepted
        # transition the decided boundary (the new subtask's first window start), as its
        # tests held until then; for a force-gated one the located boundary itself.
        data_k = -1
        if reason == "accepted":
            data_k = max(start_k, self._history.latest - self._w + 1, 0)
            start_k = self._located_contact(start_k)
        start_k = max(start_k, base, 0)
        if data_k < 0:
            data_k = start_k
        self._leave(start_k, data_k, detected, reason)
        self._begin(new, start_k, detected, reason)

    def _leave(self, start_k: int, data_k: int, detected: int, reason: str) -> None:
        """Close the current subtask: commit its data up to ``data_k`` less the guard, pool
        its attempts, end its interval at the boundary ``start_k``."""
        boundary = self._history.stamp(start_k)
        self._start_k = start_k
        self._queue.flush(data_k - self._guard)
        self._invalidate()
        if self._queue.accumulators:
            self._store.pool_attempts(self._subs[self._index], self._known)
        self._emit("exit", self._index, boundary, detected, reason)
        if self._intervals:
            self._intervals[-1].end_ns = boundary
            self._intervals[-1].data_end_ns = self._history.stamp(data_k)

    def _begin(self, new: int, start_k: int, detected: int, reason: str) -> None:
        """Enter subtask ``new`` at sample ``start_k``: its interval, accumulators and
        hypothesis (fed the buffered window)."""
        boundary = self._history.stamp(start_k)
        self._index = new
        spec = self._subs[new]
        self._emit("enter", new, boundary, detected, reason)
        self._intervals.append(Interval(spec.index, spec.name, boundary, None, self._attempt))
        self._next = None
        self._next_stale = False
        self._next_fail_n = 0
        entry_k = start_k + (self._guard if reason == "accepted" else 0)
        if not spec.has_contact:
            self._queue.begin([], entry_k)
            self._current = None
            return
        known = self._known()
        # On a retry within one task the earlier attempt's estimates constrain the windows
        # from the start (consistency test); a new cycle may be a new geometry.
        hyp = Hypothesis(
            spec,
            known,
            self.config,
            self._history.spread2,
            consistency=known if self._retrying else None,
            details=self.details,
        )
        self._queue.begin(self._store.open_attempt(spec, known), entry_k)
        self._earlier_n = self._store.earlier_samples(spec)
        pts = self._history.window()
        hyp.accepted = (hyp.replay(pts) if pts else False) and self._on_run >= self._w
        self._current = hyp
        if hyp.accepted:
            self._queue.mark(self._history.latest - self._w + 1, self._history.latest)
        self._est = None

    def _leave_free(self, stamp: int) -> None:
        """Contact began in a contact-free subtask: the next contact subtask starts (after
        release: a new cycle at the first one)."""
        nxt = self._index + 1
        while nxt < len(self._subs) and not self._subs[nxt].has_contact:
            nxt += 1
        start = self._located_force(self._history.latest, on=True)
        if nxt >= len(self._subs):
            self._attempt += 1
            nxt = next(i for i, sp in enumerate(self._subs) if sp.has_contact)
            self._emit("cycle", self._index, stamp, stamp, "contact after release")
            self._retrying = False
        self._enter(nxt, start, stamp, "force_gate")

    def _lift_off(self, pose: Pose) -> bool:
        """The gate has been off for ``liftoff_samples`` in a contact subtask: a release if
        no contact subtask before the next contact-free one has anything left to estimate,
        otherwise a retry — but only once the peg is clear of the table (the force can drop
        for a while as the peg tips into the hole). False: not a lift-off (yet)."""
        x, y, c, s, _, stamp = pose
        start = self._history.latest - self._off_run + 1
        nxt = self._index + 1
        subs = self._subs
        while nxt < len(subs) and subs[nxt].has_contact and not subs[nxt].estimates:
            nxt += 1
        if nxt < len(subs) and not subs[nxt].has_contact and self._ready():
            self._enter(nxt, self._located_force(start, on=False), stamp, "force_gate")
            return True
        h = clearance(x, y, c, s, self._known())
        if h is not None and h < self.config.liftoff_clearance:
            return False
        start = self._located_force(start, on=False)
        self._emit("retry", self._index, self._history.stamp(start), stamp, "lift_off")
        self._enter(0, start, stamp, "lift_off")
        self._attempt += 1
        self._retrying = True
        self._intervals[-1].attempt = self._attempt
        return True

    # -- reporting -----------------------------------------------------------------------

    def _skipped(self, reason: str) -> SegmenterState:
        stamp = self._input.last_stamp
        st = self._state(stamp if stamp is not None else 0, False)
        st.skipped = True
        st.skip_reason = reason
        return st

    def _state(self, stamp: int, changed: bool) -> SegmenterState:
        spec = self._subs[self._index]
        tests: list[TestRecord] = []
        hc, hn = self._current, self._next
        if self.details:
            if hc is not None:
                tests.extend(hc.records("current"))
            if hn is not None and not self._next_stale:
                tests.extend(hn.records("next"))
        self._seq += 1
        inp = self._input
        return SegmenterState(
            stamp,
            spec.index,
            spec.name,
            self._attempt,
            self._on_run > 0,
            self._gate.value,
            hc.accepted if hc is not None else False,
            tuple(tests),
            self._events,
            changed,
            inp.counts,
            inp.total,
            inp.last_reason,
            seq=self._seq,
        )

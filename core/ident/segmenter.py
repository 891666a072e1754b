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

import math
from dataclasses import replace

from propid.core.ident.anchor import MIN_FORCE_VARIATION, Anchor
from propid.core.ident.boundary import BoundaryLocator
from propid.core.ident.commit import CommitQueue
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.estimator import Estimates
from propid.core.ident.gate import ContactGate
from propid.core.ident.history import SampleHistory
from propid.core.ident.hypothesis import Hypothesis, HypothesisBuilder
from propid.core.ident.inputs import InputCheck, Pose, Raw
from propid.core.ident.outliers import SpikeFilter
from propid.core.ident.plausibility import refused
from propid.core.ident.provisional import FastPath
from propid.core.ident.records import Event, Interval, SegmenterState, TestRecord
from propid.core.ident.refine import RefineConfig
from propid.core.ident.refiner import Refiner
from propid.core.ident.second_opinion import SecondOpinion
from propid.core.ident.store import EstimateStore
from propid.core.ident.timeline import Timeline
from propid.core.ident.transition import NextSubtask
from propid.core.model.regressors import clearance
from propid.core.model.task import TaskDecomposition, load_task
from propid.core.stream.sample import Sample

__all__ = ["Event", "Interval", "Segmenter", "SegmenterState"]

#: The bad-input reason of a sample the outlier check dropped (core/ident/outliers.py).
OUTLIER_REASON = "one-sample outlier: off its track in contact and back at the next sample"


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
    refine
        The joint refinement's settings: given, the segmenter records every admitted
        sample in :attr:`refiner` (the one the service and ``identify`` refine from). It
        also records, with the default settings, when the anchoring refits
        (``SegmenterConfig.anchor_refit`` and no arm stiffness given).
    """

    def __init__(
        self,
        task: TaskDecomposition | None = None,
        config: SegmenterConfig | None = None,
        details: bool = True,
        refine: RefineConfig | None = None,
    ) -> None:
        self.details = details
        self.task = task if task is not None else load_task(None)
        self.config = config if config is not None else SegmenterConfig()
        self._subs = self.task.subtasks
        # the next subtask's data also fit this one's: a transition need not wait for a fail
        self._adds = [self.task.only_adds_contacts(i) for i in range(len(self._subs))]
        cfg = self.config
        compensated = cfg.arm_stiffness_n_per_m is not None or (
            cfg.arm_stiffness_nm_per_rad is not None
        )
        refit = cfg.anchor_after > 0 and cfg.anchor_refit and not compensated
        if refit and refine is None:
            refine = RefineConfig(window=cfg.window, boundary_guard=cfg.boundary_guard)
        #: The recorder the joint refinement (and the anchoring's refit) runs from (None:
        #: nothing recorded).
        self.refiner: Refiner | None = None
        if refine is not None:
            self.refiner = Refiner(self.task, refine, cfg.window, cfg.boundary_guard)
        self._anchor = None
        if cfg.anchor_after > 0:
            self._anchor = Anchor(
                self.task, cfg.anchor_after, cfg.attempt_max_cond, refine if refit else None,
                cfg.plausible_table_tol,
            )  # fmt: skip
        self.reset()

    def reset(self) -> None:
        """Forget everything: a new stream."""
        cfg = self.config
        w = self._w = cfg.window
        self._input = InputCheck(
            _inverse(cfg.arm_stiffness_n_per_m), _inverse(cfg.arm_stiffness_nm_per_rad)
        )
        self._spikes: SpikeFilter[tuple[Sample, Raw]] | None = None
        if cfg.outlier_threshold is not None:
            self._spikes = SpikeFilter(
                cfg.outlier_threshold, cfg.outlier_angle_threshold, cfg.force_threshold
            )
        self._gate = ContactGate(cfg)
        depth = cfg.locate_history if cfg.locate_history is not None else 4 * w
        self._history = SampleHistory(w, depth, cfg.spread_lever)
        self._locator = BoundaryLocator(cfg, self._history, depth)
        lag = cfg.commit_lag if cfg.commit_lag is not None else 2 * w
        guard = cfg.boundary_guard if cfg.boundary_guard is not None else w // 2
        self._queue = CommitQueue(self._history, lag, guard)
        # how far the next subtask's window may overlap the current's last accepted one once
        # the current fails: a next whose contacts are all known only (config.py)
        ov = guard if cfg.known_overlap is None else cfg.known_overlap
        subs, contactful = self._subs, self.task.contactful
        self._overlap = [
            ov if i + 1 < len(subs) and contactful[i + 1] and not subs[i + 1].fitted else 0
            for i in range(len(subs))
        ]
        self._store = EstimateStore(self.task, cfg)
        self._build = HypothesisBuilder(cfg, self._history, self.details)
        self._next = NextSubtask(self._build, self._queue, cfg.min_accepted)
        self._index = 0  # the current subtask, 0-based
        self._attempt = 1
        self._retrying = False  # an attempt after a lift-off (not a new cycle)
        self._current: Hypothesis | None = None
        self._earlier_n = 0  # samples earlier attempts committed to the current subtask
        self._start_k = 0  # index of the current subtask's first sample
        #: The current subtask's windows have stopped passing with the force on once.
        self._settled_once = False
        #: The lowest and highest angle (rad) of its accepted windows' newest samples.
        self._rocked = (math.inf, -math.inf)
        self._est: Estimates | None = None
        self._timeline = Timeline(self._subs)
        #: Transitions refused as physically implausible, by reason.
        self.refusals: dict[str, int] = {}
        # second opinions on refused transitions (core/ident/second_opinion.py)
        self._second = SecondOpinion(
            cfg, self._anchor, self.refiner, self._history, self._build, self._store
        )
        self._fast = None
        if cfg.fast_path:
            parts = (self._history, self._queue, self._next, self._store)
            self._fast = FastPath(self.task, cfg, *parts, adds=self._adds)
        self._seq = 0
        self._cycle_ns: int | None = None  # where the current cycle began (ns; None: first)
        if self.refiner is not None:
            self.refiner.reset()
        if self._anchor is not None:
            self._anchor.reset(stream=True)

    # -- public --------------------------------------------------------------------------

    def estimates(self) -> Estimates:
        """The combined property estimates (SI) with std, over all accepted samples."""
        if self._est is None:
            self._est = self._store.estimates()
        return self._est

    def intervals(self) -> list[Interval]:
        """Subtask runs so far (the current one with end_ns None)."""
        return list(self._timeline.intervals)

    @property
    def subtask(self) -> int:
        """Current subtask, 1-based."""
        return self._index + 1

    @property
    def live_correction(self) -> dict[str, float]:
        """The compliances the live tests correct the pose by (m/N, rad/(N·m)): a given
        arm stiffness's, or what the segmenter learned (``learn_compliance``); {} while
        they are uncorrected."""
        if not self._input.compensated:
            return {}
        c, ct = self._input.correction
        return {"arm_compliance": c, "arm_angular_compliance": ct}

    @property
    def reconsidered(self) -> dict[str, int]:
        """Refused transitions taken on a second opinion, by how
        (core/ident/second_opinion.py)."""
        return self._second.counts

    @property
    def refine_start(self) -> dict[str, float]:
        """Values (SI) for the joint refinement to fit from besides its own start
        (``Refiner.result``): the anchoring's refitted values and the compliances it
        learned; {} when it has none."""
        a = self._anchor
        if a is None or a.refine is None:
            return {}
        out = dict(a.values)
        if a.learned is not None:
            out["arm_compliance"], out["arm_angular_compliance"] = a.learned
        return out

    @property
    def bad_counts(self) -> dict[str, int]:
        """Bad-input counts by reason since reset."""
        return dict(self._input.counts)

    def update(self, sample: Sample) -> SegmenterState:
        """Process one 50 Hz sample; never raises on data (bad samples are skipped and
        counted, the state says why)."""
        out = self._process(sample)
        stamp = self._input.last_stamp
        if isinstance(out, str):
            return self._state(stamp if stamp is not None else 0, False, out)
        assert stamp is not None
        return self._state(stamp, out)

    def step(self, sample: Sample) -> list[Event]:
        """``update`` without building the state (the same decisions): this sample's events."""
        self._process(sample)
        return self._timeline.events

    # -- per sample ----------------------------------------------------------------------

    def _process(self, sample: Sample) -> bool | str:
        """One sample: whether the estimates changed, or why it was skipped. With the
        outlier check on, a suspect sample waits for the next one (core/ident/outliers.py):
        its events then come with the next sample's, decided at its stamp."""
        raw = self._input.validate(sample)
        if isinstance(raw, str):
            self._timeline.events = []
            return raw
        spikes = self._spikes
        x, y, th, stamp = raw
        if spikes is None or spikes.passes(x, y, th, sample.fy, stamp):
            return self._consume(sample, raw)  # its events start empty (new_sample)
        self._timeline.events = []
        ready, dropped = spikes.update((sample, raw), x, y, th, sample.fy, stamp)
        if dropped:
            self._input.reject(OUTLIER_REASON)
        return self._consume_all(ready, stamp)

    @property
    def holding(self) -> bool:
        """The outlier check holds a sample for the next one to decide (see :meth:`flush`)."""
        return self._spikes is not None and self._spikes.holding

    def flush(self) -> list[Event]:
        """The end of the stream: the sample the outlier check holds, if any, is processed
        (nothing comes to decide it by); its events."""
        self._timeline.events = []
        if self.holding:
            assert self._spikes is not None
            stamp = self._input.last_stamp
            assert stamp is not None
            self._consume_all(self._spikes.flush(), stamp)
        return self._timeline.events

    def _consume_all(self, ready: list[tuple[Sample, Raw]], now: int) -> bool:
        """Process the released samples in turn; the events of one released late are
        stamped as decided ``now``."""
        changed = False
        events: list[Event] = []
        for sample, raw in ready:
            changed = self._consume(sample, raw) or changed
            own = self._timeline.events
            events += own if raw[3] == now else [replace(e, detected_ns=now) for e in own]
        self._timeline.events = events
        return changed

    def _consume(self, sample: Sample, raw: Raw) -> bool:
        """One admitted sample, corrected now: whether the estimates changed."""
        pose = self._input.pose(sample, raw)
        fy = float(sample.fy)
        self._timeline.new_sample(pose[5], self._attempt)
        self._history.push(pose, fy, sample.fx, sample.torque)
        self._gate.update(fy)
        if not self.task.contactful[self._index]:
            changed = self._gate.on_run > 0
            if changed:
                self._leave_free(pose[5])
        elif self._gate.off_run >= self.config.liftoff_samples and self._lift_off(pose):
            changed = True
        else:
            changed = self._contact_step(pose)
        if changed:
            self._est = None
        if self._fast is not None:
            ev = self._timeline.events
            ev.extend(
                self._fast.step(self._index, self._current, fy, self._earlier_n, ev, self._attempt)
            )
        if self.refiner is not None:
            hc = self._current
            accepted = hc.accepted if hc is not None else False
            self.refiner.record(sample, self._index + 1, self._attempt, accepted, pose[5])
        return changed

    def _contact_step(self, pose: Pose) -> bool:
        """Feed the current hypothesis, commit what is due, then test the next one."""
        k, w = self._history.latest, self._w
        changed = settled = False
        hc, queue = self._current, self._queue
        if hc is not None:
            ok = hc.update(*pose[:5]) and self._gate.on_run >= w
            if ok and self._settled_once:
                # a slide rocked too weakly to determine the peg: on its valley
                ok = self._second.fits_valley(self._subs[self._index], self._rocked)
            if ok:
                th = pose[4]
                lo, hi = self._rocked
                if th < lo or th > hi:
                    self._rocked = (min(lo, th), max(hi, th))
            hc.accepted = ok
            if ok:
                queue.accept(k)
            elif queue.last_accepted == k - 1 and queue.waiting:
                queue.trim_run_end()
                if self._gate.on_run >= w and not self._adds[self._index]:
                    # the test failed, not the force: commit what a transition would keep
                    upto = queue.last_accepted - queue.guard - self._overlap[self._index]
                    settled = queue.settle(upto)
            if queue.commit_due(k) or settled:
                self._invalidate()
                changed = True
                n = queue.committed
                if queue.accumulators and n >= self.config.min_accepted and n >= 2 * hc.ready_n:
                    self._current = self._build.with_consistency(
                        hc, self._known(), n, self._gate.on_run
                    )
        return self._step_next(pose) or changed

    def _step_next(self, pose: Pose) -> bool:
        """Test the next subtask (core/ident/transition.py); True when it is entered."""
        nxt, queue, hc = self._next, self._queue, self._current
        k, w = self._history.latest, self._w
        # the current stopped passing with the force on and has committed all it will
        settled = (
            hc is not None
            and not hc.accepted
            and self._gate.on_run >= w
            and (queue.settled or not queue.waiting)
        )
        if settled:
            self._settled_once = True
            if nxt.hyp is None and self._take_valley(pose):
                return True
        if not nxt.ready(self._earlier_n, settled):
            return False
        # the next window must not overlap the current's last accepted one (both explain
        # the data there: the current is kept), save by ``_overlap`` once the current fails
        last = queue.last_accepted
        if last < k:
            last -= self._overlap[self._index]
        if not (self._adds[self._index] or k - w + 1 > last):
            nxt.stale = True
            return False
        i = self._index + 1
        spec = self._subs[i] if i < len(self._subs) and self.task.contactful[i] else None
        if not nxt.test(spec, self._next_known, pose, self._gate.on_run):
            # a peg turning too little for the insertion's fit (second_opinion.py)
            if not settled or nxt.hyp is None:
                return False
            if self._second.unexcited(nxt.hyp, self._input.correction) is None:
                return False
            why = None
        else:
            assert nxt.hyp is not None  # test() passed
            # against the values its windows were fitted with
            why = refused(nxt.hyp, nxt.hyp.known, self.config, self.refusals)
        if why is not None:
            hyp = self._second.consider(
                nxt.hyp, why, self._input.correction, self._timeline.intervals,
                self._cycle_ns, self._gate.on_run,
            )  # fmt: skip
            if hyp is None:
                return False
            nxt.hyp = hyp
        self._enter(
            nxt.hyp.spec.index - 1, max(k - w + 1, self._queue.entry_k + 1), pose[5], "accepted"
        )
        return True

    def _take_valley(self, pose: Pose) -> bool:
        """A slide settled with no peg determined (its rocking too weak): the insertion
        on the slide's valley (``SecondOpinion.undetermined``); True when it is entered."""
        i, k, w = self._index + 1, self._history.latest, self._w
        if i >= len(self._subs) or not self.task.contactful[i]:
            return False
        if self._adds[self._index] or k - w + 1 <= self._queue.last_accepted:
            return False  # the window overlaps the slide's last accepted one
        hyp = self._second.undetermined(
            self._subs[self._index], self._subs[i], self._known(), self._input.correction,
            self._gate.on_run,
        )  # fmt: skip
        if hyp is None:
            return False
        self._next.hyp = hyp
        self._enter(i, max(k - w + 1, self._queue.entry_k + 1), pose[5], "accepted")
        return True

    def _invalidate(self) -> None:
        self._est = None
        self._store.invalidate()

    # -- hypotheses ----------------------------------------------------------------------

    def _known(self) -> dict[str, float]:
        """Property values for substitution, of the subtasks up to the next one (all that
        the current and next hypotheses use)."""
        upto = self._subs[self._index].index + 1
        return self._store.known((self._index, self._attempt), upto)

    def _next_known(self) -> dict[str, float]:
        """``_known`` for building the next hypothesis: anchored first where due, with the
        values of the subtasks before the current one (its own is re-solved from them)."""
        a = self._anchor
        if a is None:
            return self._known()
        rec = self.refiner if a.refine is not None else None
        nxt = self._index + 1
        refit = (
            rec is not None
            and a.due(nxt, refit=True)
            and rec.force_variation(self._cycle_ns) >= MIN_FORCE_VARIATION
        )
        if a.due(nxt, refit):
            rows = None
            if refit:  # this cycle's rows (another cycle's geometry may differ)
                assert rec is not None
                since = self._cycle_ns
                runs = self._timeline.intervals
                if since is not None:
                    runs = [iv for iv in runs if iv.start_ns >= since]
                rows = lambda: rec.rows(runs, since)  # noqa: E731  (built only when refitted)
            start = self._known() if rows is not None else None
            a.solve(nxt, self._index, self._store.accumulators, rows, start)
            self._store.anchor(a.values, a.ahead)
        return self._store.ahead_of(self._known())

    # -- transitions ---------------------------------------------------------------------

    def _emit(self, kind: str, idx: int, stamp: int, detected: int, reason: str = "") -> None:
        self._timeline.emit(kind, idx, stamp, detected, self._attempt, reason)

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
            first = max(self._start_k + 1, self._queue.entry_k + 1)
            carried = self._subs[self._index].contacts
            start_k = self._locator.contact(start_k, first, self._next.hyp, carried)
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
        self._queue.flush(data_k)
        self._invalidate()
        if self._queue.accumulators:
            self._store.pool_attempts(self._subs[self._index], self._known)
        self._emit("exit", self._index, boundary, detected, reason)
        self._timeline.close(boundary, self._history.stamp(data_k))

    def _begin(self, new: int, start_k: int, detected: int, reason: str) -> None:
        """Enter subtask ``new`` at sample ``start_k``: its interval, accumulators and
        hypothesis (fed the buffered window)."""
        boundary = self._history.stamp(start_k)
        self._index = new
        if self._anchor is not None and self._anchor.ahead:
            self._anchor.entered(new)
            self._store.anchor(self._anchor.values)
        spec = self._subs[new]
        a = self._anchor
        if (
            a is not None
            and a.learned is not None
            and spec.has_contact
            and self.config.learn_compliance
        ):
            self._learn(*a.learned)
        self._emit("enter", new, boundary, detected, reason)
        self._timeline.open(new, boundary, self._attempt)
        self._next.clear()
        self._settled_once = False
        self._rocked = (math.inf, -math.inf)
        entry_k = start_k + (self._queue.guard if reason == "accepted" else 0)
        if not spec.has_contact:
            self._queue.begin([], entry_k)
            self._current = None
            return
        known = self._known()
        hyp = self._build.entered(spec, known, self._retrying, self._gate.on_run)
        self._queue.begin(self._store.open_attempt(spec, known), entry_k)
        self._earlier_n = self._store.earlier_samples(spec)
        self._current = hyp
        if hyp.accepted:
            self._queue.mark(self._history.latest - self._w + 1, self._history.latest)
        self._est = None

    def _learn(self, c: float, c_theta: float) -> None:
        """Correct the live tests for the arm compliance the anchoring's refit found (issue
        9: what the segmenter learned), from the subtask being entered on: the held samples
        too, so its first window is in one frame. The earlier subtasks' values the tests
        substitute are the refit's, in that frame (core/ident/anchor.py)."""
        c0, t0 = self._input.correction
        if (c, c_theta) == (c0, t0):
            return
        self._input.correct(c, c_theta)
        self._history.recorrect(c - c0, c_theta - t0)

    def _leave_free(self, stamp: int) -> None:
        """Contact began in a contact-free subtask: the next contact subtask starts (after
        release: a new cycle at the first one)."""
        nxt = self.task.next_contact_subtask(self._index)
        start = self._locator.force(self._history.latest, self._start_k + 1, on=True)
        if nxt is None:
            self._attempt += 1
            nxt = self.task.first_contact_subtask()
            self._emit("cycle", self._index, stamp, stamp, "contact after release")
            self._retrying = False
            if self._anchor is not None:  # a new cycle's geometry may differ
                self._anchor.reset()
                self._store.anchor({})
            self._second.reset()
            self._cycle_ns = self._history.stamp(start)
        self._enter(nxt, start, stamp, "force_gate")

    def _lift_off(self, pose: Pose) -> bool:
        """The gate has been off for ``liftoff_samples`` in a contact subtask: a release if
        no contact subtask before the next contact-free one has anything left to estimate,
        otherwise a retry — but only once the peg is clear of the table (the force can drop
        for a while as the peg tips into the hole). False: not a lift-off (yet)."""
        x, y, c, s, _, stamp = pose
        start = self._history.latest - self._gate.off_run + 1
        nxt = self.task.release_after(self._index)
        if nxt is not None and self._next.ready(self._earlier_n):
            self._enter(
                nxt, self._locator.force(start, self._start_k + 1, False), stamp, "force_gate"
            )
            return True
        h = clearance(x, y, c, s, self._known())
        if h is not None and h < self.config.liftoff_clearance:
            return False
        start = self._locator.force(start, self._start_k + 1, on=False)
        self._emit("retry", self._index, self._history.stamp(start), stamp, "lift_off")
        self._enter(0, start, stamp, "lift_off")
        self._attempt += 1
        self._retrying = True
        self._second.reset()
        self._timeline.set_attempt(self._attempt)
        return True

    # -- reporting -----------------------------------------------------------------------

    def _state(self, stamp: int, changed: bool, skipped: str | None = None) -> SegmenterState:
        spec, hc, hn, inp = self._subs[self._index], self._current, self._next.hyp, self._input
        tests: list[TestRecord] = []
        if self.details and hc is not None:
            tests += hc.records("current")
        if self.details and hn is not None and not self._next.stale:
            tests += hn.records("next")
        self._seq += 1
        accepted = hc.accepted if hc is not None else False
        provisional = self._fast.subtask if self._fast is not None else None
        return SegmenterState(
            stamp, spec.index, spec.name, self._attempt, self._gate.on_run > 0, self._gate.force,
            accepted, tuple(tests), self._timeline.events, changed, inp.counts, inp.total,
            inp.last_reason, skipped is not None, skipped, self._seq, provisional, self.refusals,
            self._second.counts,
        )  # fmt: skip

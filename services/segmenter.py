"""Segmenter service: ``teleop/sample`` (50 Hz) → ``ident/state``, ``ident/estimates``,
``ident/events``; queryables answering the current estimates, state and task.

The Zenoh callback only enqueues (runtime.Inbox); a worker thread decodes each sample
(``decode_sample_with_seq``: bad payloads are counted by kind, reported once, skipped; gaps
and backward steps in ``seq`` are counted), splits trials (core/trials.py: a forward stamp
jump of more than ``trial_gap_s`` starts a new trial, which resets the core Segmenter and
emits a ``trial`` event), and steps the core Segmenter (core/segmenter.py):

* ``ident/state``: ``SegmenterState.to_dict()`` of every sample, with ``seq`` (per
  publisher), ``trial`` (index) and ``samples`` (sample payloads handled so far, bad ones
  included), schemas/segmenter_state.schema.json;
* ``ident/estimates``: on change, ``{"stamp_ns", "seq", "trial", "subtask", "estimates",
  "chained", "refined", "samples", "refined_samples"}`` (schemas/estimates_message.schema.json):
  ``chained`` is the core Segmenter's per-subtask estimates, ``refined`` the joint refinement
  over every accepted sample of the trial (core/refiner.py; at most once per
  ``refine_period_s`` while samples stream, and at once when the stream pauses for 0.1 s or
  a trial ends), ``estimates`` the final ones (core/refine.py ``final_estimates``: refined
  where the refinement succeeded for a key, else chained). The refinement compensates the
  rig's arm compliance when ``common.arm_compliance`` is set;
* ``ident/events``: each ``Event.to_dict()`` with ``seq`` and ``trial``, and ``{"kind":
  "trial", ...}`` at each trial start (schemas/event.schema.json).

Queryables (session.Answerer, replying from our own thread): ``ident/estimates`` (the latest
estimates message; before any sample: empty estimates, trial -1), ``ident/state`` (the
latest state message), ``ident/task`` (``TaskDecomposition.to_dict()``). Memory is bounded
over days: the core Segmenter is reset at each trial, the inbox is bounded.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import zenoh

from propid.core.errors import ConfigError, MessageError
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.refine import RefineConfig, final_estimates
from propid.core.ident.segmenter import Segmenter, SegmenterState
from propid.core.model.task import TaskDecomposition, load_task
from propid.core.stream.messages import decode_sample_with_seq, to_json
from propid.core.stream.sample import Sample
from propid.core.stream.seq import SeqTracker
from propid.core.stream.trials import Split, TrialSplitter

from .config import CommonConfig, register_section
from .health import Health, Snapshot
from .rig import LearnedCompliance, rig_refine_config, rig_segmenter_config
from .runtime import BadInput, Inbox, InboxService, LoopStats, Worker, install_stop_signals
from .segmenter_checkpoint import Checkpoint, fetch_recent
from .segmenter_publish import IdentPublishers, estimates_message, trial_event
from .segmenter_refine import RefineSchedule
from .session import ESTIMATES, SAMPLE, STATE, TASK, Answerer, key
from .trial_record import TrialRecord

PROCESS = "segmenter"
_log = logging.getLogger(f"propid.{PROCESS}")
#: Wall time (s) without a sample after which the trial splitter's held candidates are
#: decided (``SegmenterService.after``): at 50 Hz, ``trial_confirm`` samples (25) take 0.5 s.
SETTLE_IDLE_S = 1.0


@dataclass
class Config:
    """``[segmenter]``: ``core`` is the core SegmenterConfig (``[segmenter.core]``, e.g.
    ``--set segmenter.core.test_mode=chi2``); ``task_file`` a task TOML ("" = the packaged
    peg-in-hole task); ``trial_gap_s`` the forward stamp jump (s of source time) that starts
    a new trial (the controller leaves ≥ 1 s); ``queue_size`` bounds the callback → worker
    queue (overflow counted as drops); ``details`` puts the per-hypothesis records in the
    published states. ``refine`` is the joint refinement's RefineConfig
    (``[segmenter.refine]``; its compliance is taken from ``common.arm_compliance`` and
    ``common.arm_angular_compliance`` when those are set), ``refine_enabled`` turns it off,
    ``refine_period_s`` bounds how often it runs while samples stream. ``trial_confirm``
    samples in a row decide a stamp jump (core/stream/trials.py: fewer forged samples never
    split a trial). ``checkpoint`` (a file path, "" = off) is where the current trial's record
    is saved every ``checkpoint_period_s``; a segmenter started with one resumes that trial
    when its first sample comes at most ``resume_gap_s`` of source time after the record's
    last."""

    common: CommonConfig = field(default_factory=CommonConfig)
    core: SegmenterConfig = field(default_factory=SegmenterConfig)
    task_file: str = ""
    trial_gap_s: float = 0.5
    queue_size: int = 10_000
    health_period_s: float = 1.0
    details: bool = True
    refine: RefineConfig = field(default_factory=RefineConfig)
    refine_enabled: bool = True
    refine_period_s: float = 1.0
    trial_confirm: int = 25
    checkpoint: str = ""
    checkpoint_period_s: float = 1.0
    resume_gap_s: float = 30.0

    def __post_init__(self) -> None:
        if not isinstance(self.trial_confirm, int) or self.trial_confirm < 1:
            raise ConfigError("segmenter.trial_confirm", "an integer >= 1", self.trial_confirm)
        for k in ("checkpoint_period_s", "resume_gap_s"):
            v = getattr(self, k)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ConfigError(f"segmenter.{k}", "a positive number (s)", v)
        if not (math.isfinite(self.refine_period_s) and self.refine_period_s > 0):
            raise ConfigError(
                "segmenter.refine_period_s", "a positive number (s)", self.refine_period_s
            )
        if not (isinstance(self.trial_gap_s, int | float) and math.isfinite(self.trial_gap_s)):
            raise ConfigError("segmenter.trial_gap_s", "a positive number (s)", self.trial_gap_s)
        if self.trial_gap_s <= 0:
            raise ConfigError("segmenter.trial_gap_s", "a positive number (s)", self.trial_gap_s)
        if not isinstance(self.queue_size, int) or self.queue_size < 1:
            raise ConfigError("segmenter.queue_size", "an integer >= 1", self.queue_size)
        if not (math.isfinite(self.health_period_s) and self.health_period_s > 0):
            raise ConfigError(
                "segmenter.health_period_s", "a positive number (s)", self.health_period_s
            )
        if self.task_file:
            try:
                load_task(self.task_file)
            except Exception as e:  # noqa: BLE001 - named in the config error
                raise ConfigError("segmenter.task_file", "a valid task TOML file", str(e)) from None

    @property
    def gap_ns(self) -> int:
        return int(round(self.trial_gap_s * 1e9))

    def task(self) -> TaskDecomposition:
        return load_task(self.task_file or None)

    def refine_config(self) -> RefineConfig:
        """``refine`` with the rig's calibrated arm compliance (common) where set."""
        return rig_refine_config(self.refine, self.common)

    def core_config(self) -> SegmenterConfig:
        """``core`` with the rig's arm stiffness (1/compliance, common) where set."""
        return rig_segmenter_config(self.core, self.common)


register_section("segmenter", Config)


class SegmenterService(InboxService):
    """The wiring, separate from ``main`` so tests can drive it in-process (``handle``): the
    trial splitting and stepping of the core Segmenter here; what it publishes in
    :class:`IdentPublishers` (services/segmenter_publish.py), when it refines in
    :class:`RefineSchedule` (services/segmenter_refine.py), the trial's checkpoint and the
    catch-up after a restart in :class:`Checkpoint` (services/segmenter_checkpoint.py)."""

    def __init__(self, config: Config, session: zenoh.Session) -> None:
        self.config = config
        self.session = session
        self.task = config.task()
        # the segmenter records the samples its anchoring and the refinement run from
        self.segmenter = Segmenter(
            self.task, config.core_config(), details=config.details, refine=config.refine_config()
        )
        self.refine = RefineSchedule(
            self.segmenter.refiner if config.refine_enabled else None, config.refine_period_s
        )
        self._chained: dict[str, Any] = {}
        self._last_stamp = 0
        self._last_subtask = 1
        self.splitter = TrialSplitter(config.gap_ns, config.trial_confirm)
        self._last_sample_t = time.monotonic()  # when the latest sample was split
        self.record = TrialRecord()
        self.stray = 0  # held samples discarded by the splitter (forged, misrouted)
        self._skip_until = -1  # live samples up to this stamp were fed by the catch-up
        self.caught_up = 0
        self.caught_up_duplicates = 0
        self.inbox = Inbox(config.queue_size)
        self.bad = BadInput(_log)
        self.checkpoint = Checkpoint(config.checkpoint, config.checkpoint_period_s, self.bad)
        self._resume = self.checkpoint.load()
        self.loop = LoopStats()
        self.samples = 0  # payloads handled (bad ones included)
        self.rejected = 0  # decoded samples the core skipped (bad input)
        self.rejected_by_reason: dict[str, int] = {}
        self.seq = SeqTracker()
        self.trial = -1
        rig = config.common.rig
        self.out = IdentPublishers(session, rig, self.bad)
        self._state_bytes: bytes | None = None
        self._est_bytes: bytes = to_json(estimates_message({}, 0, 0, -1, 1))
        self._task_bytes = to_json(self.task.to_dict())
        self._answerers = [
            Answerer(session, key(rig, ESTIMATES), self.estimates_reply),
            Answerer(session, key(rig, STATE), lambda: self._state_bytes),
            Answerer(session, key(rig, TASK), lambda: self._task_bytes),
        ]
        self._sub: zenoh.Subscriber | None = session.declare_subscriber(
            key(rig, SAMPLE), self.inbox
        )
        # subscribed first, then asked: the catch-up and the live stream overlap, never gap
        self._recent = fetch_recent(session, rig, self.bad) if self._resume is not None else []

    @property
    def published(self) -> dict[str, int]:
        """Messages published per stream ("state", "estimates", "events")."""
        return self.out.published

    @property
    def publish_errors(self) -> int:
        return self.out.errors

    @property
    def refinements(self) -> int:
        return self.refine.count

    # -- per message ----------------------------------------------------------------------

    def handle(self, payload: bytes) -> None:
        """Decode one sample payload, split trials, step the segmenter on what the splitter
        feeds, publish what it produced."""
        t = time.perf_counter()
        self.samples += 1
        try:
            sample, seq = decode_sample_with_seq(payload)
        except MessageError as e:
            self.bad.report("bad_sample", str(e))
            return
        self.seq.update(seq)
        if self._resume is not None:
            self._try_resume(sample)
        if sample.stamp_ns <= self._skip_until:
            self.caught_up_duplicates += 1  # already fed from the decimator's recent samples
            return
        self._ingest(sample, seq)
        self.loop.add(time.perf_counter() - t)

    def _ingest(self, sample: Sample, seq: int) -> None:
        """Split trials and feed the segmenter what the splitter hands back."""
        self._last_sample_t = time.monotonic()
        self._apply(self.splitter.step(sample, seq), seq)

    def _apply(self, sp: Split, seq: int | None) -> None:
        """Act on the splitter's answer (to the sample of ``seq``, None: to none): count
        strays and losses, start a trial, feed."""
        if sp.outliers:
            self.stray += sp.outliers
            self.bad.report("stray_sample", f"{sp.outliers} held sample(s) did not continue")
        if sp.new_trial:
            self._new_trial(sp.feed[0].stamp_ns, sp.reason, self.trial >= 0 or seq == 0)
        elif sp.missing:
            self.record.gaps += 1
            self.record.missing += sp.missing
            _log.info("trial %d: %s", self.trial, sp.reason or f"{sp.missing} samples missing")
        for s in sp.feed:
            self._step(s)
        stamp, last_seq = self.splitter.last
        self.record.last_stamp = -1 if stamp is None else stamp
        self.record.last_seq = -1 if last_seq is None else last_seq

    def _feed(self, sample: Sample) -> SegmenterState:
        """Record ``sample``, step the segmenter and the refiner on it; the state."""
        self.record.add(sample)
        state = self.segmenter.update(sample)
        if not state.skipped:
            self._last_stamp, self._last_subtask = state.stamp_ns, state.subtask
        return state

    def _step(self, sample: Sample) -> None:
        state = self._feed(sample)
        if state.skipped:
            self.rejected += 1
            reason = state.skip_reason or "?"
            self.rejected_by_reason[reason] = self.rejected_by_reason.get(reason, 0) + 1
            self.bad.report("rejected_sample", reason)
        state.seq = self.out.seq["state"]
        d = state.to_dict()
        d["trial"] = self.trial
        d["samples"] = self.samples + self.inbox.oversized  # payloads handled, bad included
        data = to_json(d)
        self._state_bytes = data
        self.out.put("state", data)
        for ev in state.events:
            self.out.event(ev.to_dict(), self.trial)
        if state.events or state.estimates_changed:
            self.refine.mark_stale()
        if state.estimates_changed:
            self._chained = self.segmenter.estimates().to_dict()
            self._publish_estimates()

    # -- checkpoint and resume ------------------------------------------------------------

    def _try_resume(self, sample: Sample) -> None:
        """Resume the checkpointed trial if ``sample`` continues it: re-feed its samples to
        the fresh segmenter and refiner (nothing published), then go on."""
        rec, self._resume = self._resume, None
        assert rec is not None
        d = sample.stamp_ns - rec.last_stamp
        if not (len(rec) and 0 < d <= self.config.resume_gap_s * 1e9):
            _log.info("checkpoint of trial %d not continued (%.3f s later)", rec.trial, d * 1e-9)
            return
        self.trial, self.record = rec.trial, TrialRecord(rec.trial, rec.from_start)
        if rec.rig_prior:  # the compliance learned before the restart, as then
            self._restore_learned(rec.rig_prior, rec.learned_trials)
        self.record.rig_prior, self.record.learned_trials = rec.rig_prior, rec.learned_trials
        for s in rec.samples():
            self._feed(s)
        self.record.gaps, self.record.missing = rec.gaps, rec.missing
        self.record.resumed = True
        self.splitter.resume(rec.trial, rec.last_stamp, rec.last_seq if rec.last_seq >= 0 else None)
        recent = [(s, q) for s, q in self._recent if s.stamp_ns > rec.last_stamp]
        self._recent = []
        for s, q in recent:  # what was published while this process was down
            self._ingest(s, q)
        self.caught_up = len(recent)
        self._skip_until = recent[-1][0].stamp_ns if recent else -1
        self._chained = self.segmenter.estimates().to_dict()
        self.refine.mark_stale()
        _log.info(
            "resumed trial %d from its checkpoint (%d samples) and caught up %d",
            rec.trial,
            len(rec),
            len(recent),
        )

    def save_checkpoint(self, force: bool = False) -> None:
        """Write the trial record to ``checkpoint`` (at most every ``checkpoint_period_s``)."""
        if self.trial >= 0:
            self.checkpoint.save(self.record, force)

    # -- estimates, refinement, trials ----------------------------------------------------

    def _estimates_bytes(self, seq: int) -> bytes:
        chained = self._chained
        refined = self.refine.result
        final = final_estimates(chained, refined) if refined is not None else chained
        msg = estimates_message(
            final,
            self._last_stamp,
            seq,
            self.trial,
            self._last_subtask,
            chained=chained,
            refined=refined,
            samples=self.samples,
            refined_samples=self.refine.at,
            refining=self.refine.stale,
            record=self.record,
        )
        msg["rig_prior"] = self.refine.prior
        msg["live_correction"] = self.segmenter.live_correction
        return to_json(msg)

    def _publish_estimates(self) -> None:
        self.out.put("estimates", self._estimates_bytes(self.out.seq["estimates"]))

    def estimates_reply(self) -> bytes:
        """The answer to an ``ident/estimates`` query: the estimates message built now (from
        the Answerer's thread: it only reads attributes the worker replaces whole)."""
        if self.trial < 0:
            return self._est_bytes
        return self._estimates_bytes(max(self.out.seq["estimates"] - 1, 0))

    def refresh_refined(self) -> None:
        """Run the joint refinement over the trial so far and publish the estimates (the
        worker calls this; tests may too)."""
        t = time.perf_counter()
        seg = self.segmenter
        if not self.refine.run(seg.intervals, self.samples, self.bad, lambda: seg.refine_start):
            return
        self._publish_estimates()
        self.refine.publishing = False
        self.loop.add(time.perf_counter() - t)

    def _flush_held(self) -> None:
        """A trial's end: the sample the outlier check still holds is decided now
        (``Segmenter.flush``), its events published, rather than lost with the reset."""
        if not self.segmenter.holding:
            return
        for ev in self.segmenter.flush():
            self.out.event(ev.to_dict(), self.trial)
        self._chained = self.segmenter.estimates().to_dict()
        self.refine.mark_stale()

    def _new_trial(self, stamp_ns: int, reason: str = "", from_start: bool = True) -> None:
        if self.trial >= 0:
            self._flush_held()
            self.refresh_refined()  # the previous trial's last estimates are its final ones
            self.segmenter.reset()
            self.refine.reset_refiner()
            self._learn_compliance()
        self.trial += 1
        self.record = TrialRecord(self.trial, from_start)
        self.record.rig_prior = dict(self.refine.prior)
        self.record.learned_trials = self.refine.learned.trials
        self.save_checkpoint(force=True)
        self._chained = {}
        self.refine.clear()
        self._last_stamp, self._last_subtask = stamp_ns, 1
        self._est_bytes = to_json(
            estimates_message(
                {}, stamp_ns, 0, self.trial, 1, samples=self.samples, record=self.record
            )
        )
        self.out.event(trial_event(self.task.subtasks[0], stamp_ns, self.trial, reason), self.trial)
        _log.info(
            "trial %d begins at %.3f s%s%s",
            self.trial,
            stamp_ns * 1e-9,
            f" ({reason})" if reason else "",
            "" if from_start else "; started mid-trial: its estimates are flagged incomplete",
        )

    def _restore_learned(self, prior: dict[str, float], trials: int) -> None:
        """A resumed trial: the learned compliance it started from (its checkpoint's)."""
        learned = self.refine.learned
        learned.values, learned.trials = dict(prior), trials
        self.refine.prior = learned.common()
        self._use_learned(learned)

    def _learn_compliance(self) -> None:
        """An uncalibrated rig: the compliance the last trial identified becomes the next
        trial's — the segmenter's correction and the refinement's prior (services/rig.py)."""
        learned = self.refine.learn(calibrated=self.config.common.arm_compliance is not None)
        if learned is not None:
            self._use_learned(learned)
            _log.info("the arm's compliance from trial %d: %s", self.trial, learned.common())

    def _use_learned(self, learned: LearnedCompliance) -> None:
        """The segmenter and refinement from now on: with the learned compliance."""
        core, rcfg = learned.configs(self.config.core, self.config.refine)
        self.segmenter = Segmenter(self.task, core, details=self.config.details, refine=rcfg)
        if self.refine.refiner is not None:
            self.refine.refiner = self.segmenter.refiner

    # -- loop, health, shutdown -----------------------------------------------------------

    def after(self, item: Any) -> None:
        """Refine when the stream paused (``item`` None) or the refine period passed; once
        it has paused for :data:`SETTLE_IDLE_S`, decide the samples the trial splitter
        still holds (``TrialSplitter.settle``): the stream may have ended a few samples
        after a stamp jump, and they would wait for good, neither fed nor counted."""
        idle = time.monotonic() - self._last_sample_t >= SETTLE_IDLE_S
        if item is None and self.splitter.held and idle:
            self._apply(self.splitter.settle(), None)
        if self.refine.due(item is None):
            self.refresh_refined()
        self.save_checkpoint()

    def finish(self) -> None:
        self._flush_held()
        self.refresh_refined()
        self.save_checkpoint(force=True)

    def snapshot(self) -> Snapshot:
        counts = {
            "samples": self.samples + self.inbox.oversized,
            "trials": self.trial + 1,
            "refinements": self.refine.count,
            "refine_pending": int(self.refine.pending),
            "rejected": self.rejected,
            "trial_gaps": self.record.gaps,
            "trial_missing_samples": self.record.missing,
            "trial_complete": int(self.record.complete),
            "stray_samples": self.stray,
            "caught_up": self.caught_up,
            "caught_up_duplicates": self.caught_up_duplicates,
            "held_samples": self.splitter.held,
            "seq_gaps": self.seq.missing,
            "seq_backwards": self.seq.backwards,
            "seq_resets": self.seq.resets,
            "seq_outliers": self.seq.outliers,
            "publish_errors": self.out.errors,
            "compliance_learned_trials": self.refine.learned.trials,
            **{f"published_{k}": v for k, v in self.out.published.items()},
            **{f"rejected:{k}": v for k, v in self.rejected_by_reason.items()},
        }
        counts["query_dropped"] = sum(a.dropped for a in self._answerers)
        losses = {
            "seq_gaps": self.seq.missing,
            "query_dropped": counts["query_dropped"],
            "trial_missing_samples": self.record.missing,
        }
        return self.inbox_snapshot(counts, "sample", losses)

    def close(self) -> None:
        self._unsubscribe()
        for a in self._answerers:
            a.stop()
        self.out.close()


def main(config: Config, session: zenoh.Session, stop: threading.Event | None = None) -> int:
    """``propid segmenter``: run until SIGINT/SIGTERM (or ``stop``). Prints one JSON line
    ``{"segmenter": counts}``; returns 0, 1 if the worker crashed or samples were dropped."""
    stop = stop or threading.Event()
    restore = install_stop_signals(stop)
    svc = SegmenterService(config, session)
    worker = Worker("segmenter", svc.run, stop)
    health = Health(session, config.common.rig, PROCESS, svc.snapshot, config.health_period_s)
    try:
        health.start()
        worker.start()
        _log.info(
            "segmenting %s (task %s, %s mode)",
            key(config.common.rig, SAMPLE),
            svc.task.name,
            svc.segmenter.config.test_mode.value,
        )
        stop.wait()
        worker.join(timeout=10)
    finally:
        stop.set()
        health.stop()
        svc.close()
        restore()
    print(json.dumps({PROCESS: svc.snapshot().counts}), flush=True)
    return 1 if worker.error is not None or svc.inbox.drops else 0

"""Controller service: runs simulated trials and publishes ``teleop/raw`` and ``sim/truth``.

Each trial is a ``propid.core.sim.trial.SimulatedTrial`` stepped in blocks of ``block`` 10 kHz
steps, paced block by block (services/pacing.py, absolute deadlines, ``pacing`` = "spin" or
"sleep") or step by step (``pacing`` = "step": each 100 µs step at its own deadline, sleep then
spin, SCHED_FIFO with ``rt_priority``; lateness and overruns in health are then per step) to
``speed`` × real time, or "max":
as fast as the reliable, BLOCKing publishers let it. The loop never waits for the network:
blocks go through a bounded queue (runtime.PublishQueue, ``publish_queue`` messages) to a
publishing thread; a full queue drops (counted, health "degraded"), and the publishers DROP on
a congested link (session.STREAM_QOS) so a stopped subscriber costs its own data only. At
speed "max" the queue and the publishers block instead (back-pressure is the point).

The source clock is continuous over trials: trial k+1 starts
``max(pause_s, 1 s)`` of source time after trial k ended (so downstream filters see a gap and
restart), and ``seq`` keeps counting. Health reports the achieved rate, lateness and overruns.
Prints one JSON line at the end: the trials run with their true geometry.
"""

from __future__ import annotations

import json
import logging
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Literal

import zenoh

from propid.core.stream.messages import encode_raw_block, encode_truth_block
from propid.core.stream.raw import CONTROL_PERIOD_NS, RawBlock, TruthBlock

from .config import ControllerConfig
from .health import Health, Snapshot, alive_key
from .pacing import Pacer, PacingConfig
from .runtime import LoopStats, LossMonitor, PublishQueue, install_stop_signals
from .session import RAW, TRUTH, declare_stream_publisher

PROCESS = "controller"
_log = logging.getLogger(f"propid.{PROCESS}")
_MIN_TRIAL_GAP_NS = 1_000_000_000


@dataclass
class TrialRecord:
    index: int
    seed: int
    geometry: dict[str, float]
    start_stamp_ns: int
    end_stamp_ns: int = 0
    blocks: int = 0
    completed: bool = False


@dataclass
class _Counters:
    blocks: int = 0
    truth_blocks: int = 0
    publish_errors: int = 0
    trials_started: int = 0
    trials_completed: int = 0
    source_ns: int = 0
    last_error: str = ""
    trials: list[TrialRecord] = field(default_factory=list)


def _restamped(raw: RawBlock, truth: TruthBlock, offset_ns: int, seq: int):
    r = RawBlock(raw.stamp_ns + offset_ns, seq, raw.columns, raw.switch, raw.period_ns)
    t = TruthBlock(
        truth.stamp_ns + offset_ns,
        seq,
        truth.subtask,
        truth.contacts,
        truth.geometry,
        truth.period_ns,
    )
    return r, t


def _trials(config: ControllerConfig) -> Iterator[int]:
    k = 0
    while config.trials == 0 or k < config.trials:
        yield k
        k += 1


def wait_for_processes(
    session: zenoh.Session, rig: str, names: list[str], timeout_s: float, stop: threading.Event
) -> list[str]:
    """Block until every process in ``names`` has its liveliness token (or timeout/stop);
    the names still missing."""
    missing = list(names)
    deadline = time.monotonic() + timeout_s
    while missing and not stop.is_set() and time.monotonic() < deadline:
        for name in list(missing):
            replies = session.liveliness().get(alive_key(rig, name), timeout=0.5)
            if any(r.ok is not None for r in replies):
                missing.remove(name)
        if missing:
            stop.wait(0.05)
    return missing


class ControllerService:
    """The trial loop, separate from ``main`` so tests can run it in-process."""

    def __init__(self, config: ControllerConfig, session: zenoh.Session) -> None:
        from propid.core.sim.trial import SimulatedTrial, TrialConfig  # heavy: load on use

        self._trial_cls = SimulatedTrial
        self._trial_cfg = TrialConfig
        self.config = config
        self.session = session
        rig = config.common.rig
        max_mode = config.speed == "max"
        self._raw = declare_stream_publisher(session, rig, RAW, block=max_mode)
        self._truth = (
            declare_stream_publisher(session, rig, TRUTH, block=max_mode) if config.truth else None
        )
        pubs: dict[str, Any] = {"raw": self._raw}
        if self._truth is not None:
            pubs["truth"] = self._truth
        self.pq = PublishQueue(
            pubs,
            {"raw": encode_raw_block, "truth": encode_truth_block},
            config.publish_queue,
            block=max_mode,
            hold_s=0.0 if max_mode else config.hold_s,
            name="controller-publish",
        )
        self.c = _Counters()
        self.loop = LoopStats()
        self.losses = LossMonitor(_log)
        self.per_step = config.pacing == "step" and not max_mode
        mode: Literal["spin", "sleep", "max"] = "max" if max_mode else "spin"
        if not max_mode and config.pacing == "sleep":
            mode = "sleep"
        self.pacer = Pacer(
            PacingConfig(
                mode=mode,
                period_ns=CONTROL_PERIOD_NS if self.per_step else config.block * CONTROL_PERIOD_NS,
                speed=1.0 if max_mode else float(config.speed),
                rt_priority=0 if max_mode else config.rt_priority,
            )
        )
        self._overruns = 0
        self._resyncs = 0
        self._paced = 0
        self._wall0 = time.monotonic()
        self._src0 = 0

    def _sync_counts(self) -> None:
        """Counters of what the publishing thread actually published."""
        pq = self.pq
        self.c.blocks = pq.published["raw"]
        self.c.truth_blocks = pq.published.get("truth", 0)
        self.c.publish_errors = pq.errors
        if pq.last_error:
            self.c.last_error = pq.last_error

    def run(self, stop: threading.Event) -> None:
        cfg = self.config
        offset = 0
        seq = 0
        for k in _trials(cfg):
            if stop.is_set():
                break
            trial = self._trial_cls(
                self._trial_cfg(
                    seed=cfg.seed + k, randomise=cfg.randomise, max_seconds=cfg.max_trial_s
                )
            )
            rec = TrialRecord(k, cfg.seed + k, trial.geometry.as_properties(), offset)
            self.c.trials.append(rec)
            self.c.trials_started += 1
            _log.info("trial %d (seed %d) starts at source %.3f s", k, rec.seed, offset * 1e-9)
            self.pacer.start()
            if k == 0 and self.pacer.realtime_report:
                _log.info("pacing: %s", ", ".join(self.pacer.realtime_report))
            end = offset
            while not trial.done and not stop.is_set():
                t = time.perf_counter()
                if self.per_step:  # each 100 µs step at its own deadline
                    for _ in range(cfg.block):
                        self.pacer.wait()
                        trial.step()
                        if trial.done:
                            break
                    block = trial.take_block()
                else:
                    self.pacer.wait()  # block k is due k block periods / speed after the start
                    t = time.perf_counter()
                    block = trial.run_block(cfg.block)
                raw, truth = _restamped(*block, offset, seq)
                self.pq.offer("raw", raw)  # never waits (except at speed "max")
                if self._truth is not None:
                    self.pq.offer("truth", truth)
                rec.blocks += 1
                seq += 1
                end = raw.stamp_ns + raw.n * raw.period_ns
                self.c.source_ns = end
                self.loop.add(time.perf_counter() - t)
            rec.end_stamp_ns = end
            rec.completed = trial.done
            self.c.trials_completed += trial.done
            _log.info(
                "trial %d %s after %.3f s",
                k,
                "done" if trial.done else "stopped",
                (end - offset) * 1e-9,
            )
            offset = end + max(int(cfg.pause_s * 1e9), _MIN_TRIAL_GAP_NS)
            offset += -offset % 20_000_000  # next trial starts on the 50 Hz grid
            last = cfg.trials != 0 and k + 1 >= cfg.trials
            if not last and cfg.pause_s > 0:
                stop.wait(cfg.pause_s)

    def snapshot(self) -> Snapshot:
        self._sync_counts()
        c = self.c
        wall = max(time.monotonic() - self._wall0, 1e-9)
        timing = {
            "source_s": c.source_ns * 1e-9,
            "speed_achieved": c.source_ns * 1e-9 / wall,
            "rate_blocks_per_s": c.blocks / wall,
            **self.loop.summary("block"),
        }
        pacing = self.pacer.stats.snapshot(self.pacer.clock.now_ns())  # since the last report
        timing.update({k: v for k, v in pacing.items() if k.startswith("lateness")})
        timing["paced_rate_hz"] = pacing["rate_hz"]  # steps (step mode) or blocks per second
        self._overruns += int(pacing["overruns"])
        self._paced += int(pacing["steps"])
        self._resyncs += int(pacing["resyncs"])
        counts = {
            "blocks": c.blocks,
            "truth_blocks": c.truth_blocks,
            "publish_errors": c.publish_errors,
            "trials_started": c.trials_started,
            "trials_completed": c.trials_completed,
            "overruns": self._overruns,
            "resyncs": self._resyncs,
            "paced": self._paced,
            "publish_offered": self.pq.offered,
            "publish_dropped": self.pq.dropped,
            "publish_queued": self.pq.qsize(),
            "publish_queue_high_water": self.pq.high_water,
            "publish_held_ms": int(self.pq.held_s * 1e3),
        }
        timing.update(self.pq.put_stats.summary("put"))
        lost = {
            "publish_dropped": self.pq.dropped,
            "publish_errors": c.publish_errors,
            "publish_held_ms": int(self.pq.held_s * 1e3),  # subscribers gone: data delayed
        }
        degraded = self.losses.update(lost)
        reason = self.losses.reason or c.last_error
        return Snapshot(counts, timing, reason, "degraded" if degraded else "ok")

    def summary(self) -> dict[str, Any]:
        return {
            "trials": [vars(t) for t in self.c.trials],
            **self.snapshot().counts,
        }

    def close(self) -> None:
        self.pacer.close()  # leaves SCHED_FIFO if it was entered
        self.pq.close()
        self._sync_counts()
        self._raw.undeclare()
        if self._truth is not None:
            self._truth.undeclare()


#: The controller process's GIL switch interval (s): the publish thread waits at most this.
_GIL_SWITCH_S = 0.0005


def main(
    config: ControllerConfig, session: zenoh.Session, stop: threading.Event | None = None
) -> int:
    """``propid controller``: run ``trials`` trials (0 = until SIGINT/SIGTERM or ``stop``).
    Returns 0 (1 on publish errors)."""
    stop = stop or threading.Event()
    restore = install_stop_signals(stop)
    # The control loop spins between steps holding the GIL; the publishing thread must get
    # it within a fraction of a block period, not CPython's default 5 ms switch interval.
    switch = sys.getswitchinterval()
    sys.setswitchinterval(_GIL_SWITCH_S)
    svc = ControllerService(config, session)
    health = Health(session, config.common.rig, PROCESS, svc.snapshot, config.health_period_s)
    try:
        health.start()
        if config.wait_for:
            missing = wait_for_processes(
                session, config.common.rig, list(config.wait_for), config.wait_timeout_s, stop
            )
            if missing:
                _log.warning(
                    "starting without %s (not alive after %.0f s)", missing, config.wait_timeout_s
                )
        svc.run(stop)
    finally:
        health.stop()
        svc.close()
        restore()
        sys.setswitchinterval(switch)
    print(json.dumps({PROCESS: svc.summary()}), flush=True)
    return 1 if svc.c.publish_errors or svc.pq.dropped else 0

"""Decimator service: ``teleop/raw`` (10 kHz blocks) → ``teleop/sample`` (50 Hz samples).

The Zenoh callback only enqueues (runtime.Inbox); a worker thread decodes, decimates
(core/decimate.py) and publishes reliably, dropping on a congested link (session.STREAM_QOS).
Bad payloads are counted by kind, the first
of each kind logged with its reason, and skipped. Health on ``health/decimator``.
"""

from __future__ import annotations

import json
import logging
import threading
import time

import zenoh

from propid.core.stream.decimate import Decimator
from propid.core.stream.messages import MessageError, decode_raw_block, encode_sample
from propid.core.stream.seq import SeqTracker

from .config import DecimatorServiceConfig
from .health import Health, Snapshot
from .runtime import BadInput, Inbox, InboxService, LoopStats, Worker, install_stop_signals
from .session import RAW, SAMPLE, declare_stream_publisher, key

PROCESS = "decimator"
_log = logging.getLogger(f"propid.{PROCESS}")


class DecimatorService(InboxService):
    """The wiring, separate from ``main`` so tests can drive it in-process."""

    def __init__(self, config: DecimatorServiceConfig, session: zenoh.Session) -> None:
        self.config = config
        self.session = session
        self.decimator = Decimator(config.core())
        self.inbox = Inbox(config.queue_size)
        self.bad = BadInput(_log)
        self.loop = LoopStats()
        self.published = 0
        self.publish_errors = 0
        self._seq = 0
        self.seq = SeqTracker()  # raw blocks' seq (forgery-proof; the core's own count is not)
        rig = config.common.rig
        self._pub = declare_stream_publisher(session, rig, SAMPLE)
        self._sub: zenoh.Subscriber | None = session.declare_subscriber(key(rig, RAW), self.inbox)

    def handle(self, payload: bytes) -> None:
        """Decode one raw-block payload, decimate, publish the samples."""
        t = time.perf_counter()
        try:
            block = decode_raw_block(payload)
        except MessageError as e:
            self.bad.report("bad_raw_block", str(e))
            return
        self.seq.update(block.seq)
        before = dict(self.decimator.errors)
        samples = self.decimator.update(block)
        for kind, n in self.decimator.errors.items():
            if n > before.get(kind, 0):
                self.bad.report(f"raw_{kind}", self.decimator.last_error)
        for s in samples:
            try:
                self._pub.put(encode_sample(s, self._seq))
                self._seq += 1
                self.published += 1
            except (MessageError, zenoh.ZError) as e:
                self.publish_errors += 1
                self.bad.report("publish", str(e))
        self.loop.add(time.perf_counter() - t)

    def snapshot(self) -> Snapshot:
        d = self.decimator.counts
        counts = {
            "published": self.published,
            "publish_errors": self.publish_errors,
            **{f"raw_{k}": v for k, v in d.items() if k not in ("seq_gaps", "missing_blocks")},
            "raw_seq_gaps": self.seq.gaps,
            "raw_missing_blocks": self.seq.missing,
            "raw_seq_resets": self.seq.resets,
            "raw_seq_outliers": self.seq.outliers,
        }
        return self.inbox_snapshot(counts, "block", {"raw_missing_blocks": self.seq.missing})

    def close(self) -> None:
        self._unsubscribe()
        self._pub.undeclare()


def main(
    config: DecimatorServiceConfig, session: zenoh.Session, stop: threading.Event | None = None
) -> int:
    """``propid decimator``: run until SIGINT/SIGTERM (or ``stop``). Returns 0, 1 if the
    worker crashed or messages were dropped."""
    stop = stop or threading.Event()
    restore = install_stop_signals(stop)
    svc = DecimatorService(config, session)
    worker = Worker("decimator", svc.run, stop)
    health = Health(session, config.common.rig, PROCESS, svc.snapshot, config.health_period_s)
    try:
        health.start()
        worker.start()
        _log.info(
            "decimating %s → %s (%s, delay %.1f ms)",
            key(config.common.rig, RAW),
            key(config.common.rig, SAMPLE),
            config.mode,
            svc.decimator.delay_ns / 1e6,
        )
        stop.wait()
        worker.join(timeout=10)
    finally:
        stop.set()
        health.stop()
        svc.close()
        restore()
    snap = svc.snapshot()
    print(json.dumps({PROCESS: snap.counts}), flush=True)
    return 1 if worker.error is not None or svc.inbox.drops else 0

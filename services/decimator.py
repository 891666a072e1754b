"""Decimator service: ``teleop/raw`` (10 kHz blocks) → ``teleop/sample`` (50 Hz samples).

The Zenoh callback only enqueues (runtime.Inbox); a worker thread decodes, decimates
(core/decimate.py) and publishes reliably, dropping on a congested link (session.STREAM_QOS).
Raw blocks it missed (a seq jump its stamps agree with) make its output ``seq`` skip the
samples they would have given, so downstream a loss is not mistaken for a trial boundary.
Bad payloads are counted by kind, the first
of each kind logged with its reason, and skipped. Health on ``health/decimator``.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque

import zenoh

from propid.core.stream.decimate import Decimator
from propid.core.stream.messages import MessageError, decode_raw_block, encode_sample
from propid.core.stream.raw import RawBlock
from propid.core.stream.seq import SeqTracker
from propid.core.stream.trials import SAMPLE_PERIOD_NS

from .config import DecimatorServiceConfig
from .health import Health, Snapshot
from .runtime import BadInput, Inbox, InboxService, LoopStats, Worker, install_stop_signals
from .session import RAW, RECENT, SAMPLE, Answerer, declare_stream_publisher, key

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
        self.seq_skipped = 0  # output seq numbers skipped over missed source time
        self._prev_raw: tuple[int, int, int] | None = None  # seq, end stamp, duration (ns)
        self._bump = False
        self._last_out: int | None = None
        rig = config.common.rig
        self._pub = declare_stream_publisher(session, rig, SAMPLE)
        self._recent: deque[bytes] = deque(maxlen=max(1, int(config.recent_s * 50)))
        self._answer = (
            Answerer(session, key(rig, RECENT), self.recent_reply) if config.recent_s > 0 else None
        )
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
        self._bump |= self._raw_loss(block)
        before = dict(self.decimator.errors)
        samples = self.decimator.update(block)
        for kind, n in self.decimator.errors.items():
            if n > before.get(kind, 0):
                self.bad.report(f"raw_{kind}", self.decimator.last_error)
        for s in samples:
            if self._bump and self._last_out is not None:
                k = round((s.stamp_ns - self._last_out) / SAMPLE_PERIOD_NS) - 1
                if k > 0:  # the samples the missed blocks would have given: seq says so
                    self._seq += k
                    self.seq_skipped += k
                self._bump = False
            self._last_out = s.stamp_ns
            try:
                data = encode_sample(s, self._seq)
                self._recent.append(data)
                self._pub.put(data)
                self._seq += 1
                self.published += 1
            except (MessageError, zenoh.ZError) as e:
                self.publish_errors += 1
                self.bad.report("publish", str(e))
        self.loop.add(time.perf_counter() - t)

    def _raw_loss(self, block: RawBlock) -> bool:
        """True when raw blocks were missed before ``block``: its seq jumped forward and its
        stamp agrees (within one block). The output seq then skips the samples those blocks
        would have given, so the segmenter tells loss from a pause of the source
        (core/stream/trials.py). A forged seq or stamp alone does not agree."""
        dur = block.n * block.period_ns
        prev, self._prev_raw = self._prev_raw, (block.seq, block.stamp_ns + dur, dur)
        if prev is None:
            return False
        jump = block.seq - prev[0]
        if not 1 < jump <= self.seq.max_jump:
            return False
        return abs((block.stamp_ns - prev[1]) - (jump - 1) * prev[2]) <= prev[2]

    def recent_reply(self) -> bytes:
        """``{"samples": [sample, ...]}``: the samples published in the last ``recent_s``."""
        return b'{"samples":[' + b",".join(list(self._recent)) + b"]}"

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
            "seq_skipped": self.seq_skipped,
        }
        return self.inbox_snapshot(counts, "block", {"raw_missing_blocks": self.seq.missing})

    def close(self) -> None:
        self._unsubscribe()
        if self._answer is not None:
            self._answer.stop()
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

"""Pipeline benchmark: recorder throughput at 10× the nominal rates, replay speed.

    python bench/pipeline.py [--seconds 3] [--replay-seconds 30] [--json]

Prints one ``name: value`` line per figure (or one JSON object with ``--json``):

* ``recorder_msgs_per_s``, ``recorder_mb_per_s``, ``lost``: a recorder *process* (the real
  ``services/recorder.py`` main) archives ``--seconds`` of traffic published over Zenoh on
  loopback at 10× the nominal rates of docs/design.md (raw blocks 100/s, truth 100/s, samples
  50/s, segmenter state 50/s, estimates, events, health); rate = messages (payload MB)
  archived per second of wall time, ``lost`` = published − read back from the archive.
* ``recorder_capacity_msgs_per_s`` / ``_mb_per_s``: the same mix published as fast as the
  recorder takes it (reliable + BLOCK), ``capacity_lost`` likewise.
* ``replay_speedup``: an archive of ``--replay-seconds`` of nominal-rate traffic replayed as
  fast as possible (``speed = "max"``) over Zenoh on loopback into a subscriber in another
  session; archive span / wall time until the subscriber had every message.

* ``latency_ms_p50`` / ``latency_ms_p99`` (and ``_max``): real decimator and segmenter
  *processes* on loopback; ``--latency-seconds`` of a simulated trial's raw blocks published
  at the nominal rate (100 blocks/s, paced); for each ``ident/state`` the wall time from the
  publication of the raw block holding its sample (decimator delay included) to the state's
  arrival in the bench's own session (the same clock: perf_counter). Target p99 ≤ 5 ms.

Each figure is a function (``bench_recorder``, ``bench_replay``, ``bench_latency``) and all
are printed from one run.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from propid.core.model.properties import Geometry
from propid.core.stream import messages as codec
from propid.core.stream.raw import RAW_FIELDS, RawBlock, TruthBlock
from propid.core.stream.sample import Sample
from propid.services.archive import iter_messages
from propid.services.config import CommonConfig
from propid.services.recorder import ArchiveWriter
from propid.services.replay import Config as ReplayConfig
from propid.services.replay import run as replay_run
from propid.services.session import declare_publisher, key, open_session

#: Nominal message rates (per second) of each topic (docs/design.md).
NOMINAL_HZ: dict[str, float] = {
    "teleop/raw": 100.0,
    "sim/truth": 100.0,
    "teleop/sample": 50.0,
    "ident/state": 50.0,
    "ident/estimates": 2.0,
    "ident/events": 1.0,
    "health/controller": 1.0,
    "health/decimator": 1.0,
    "health/segmenter": 1.0,
}
MB = 1e6
_T0 = 1_765_600_000 * 10**9


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


# ---------------------------------------------------------------------------- traffic


def _payload(topic: str, seq: int, rng: np.random.Generator, pool: dict[str, list[Any]]) -> bytes:
    """A realistic message of ``topic`` (real encoders where core has them)."""
    stamp = _T0 + seq * 10**7
    if topic == "teleop/raw":
        cols = pool.setdefault("raw", [])
        if len(cols) < 8:  # a few distinct column sets: encoding cost stays off the clock
            cols.append({f: np.cumsum(rng.normal(size=100)) * 1e-4 for f in RAW_FIELDS})
        c = cols[seq % len(cols)]
        return codec.encode_raw_block(RawBlock(stamp, seq, c, rng.random(100) > 0.9))
    if topic == "sim/truth":
        sub = np.full(100, 1 + seq // 500 % 7, dtype=np.int64)
        tb = TruthBlock(stamp, seq, sub, np.full(100, 3, dtype=np.int64), Geometry())
        return codec.encode_truth_block(tb)
    if topic == "teleop/sample":
        x = rng.normal(size=9) * 1e-2
        return codec.encode_sample(Sample(stamp, *map(float, x), switch=False), seq)
    body: dict[str, Any] = {"stamp_ns": stamp, "seq": seq}
    if topic == "ident/state":
        body |= {"subtask": 3, "contact": "bottom", "window": 25, "residual": 1e-4}
        body["theta"] = rng.normal(size=4).tolist()
    elif topic == "ident/estimates":
        body["estimates"] = {k: {"value": 0.01, "std": 1e-4} for k in ("peg_width", "hole_depth")}
    elif topic == "ident/events":
        body |= {"kind": "subtask", "subtask": 1 + seq % 7}
    else:
        body |= {"process": topic.split("/")[1], "status": "ok", "counts": {"received": seq}}
    return json.dumps(body, separators=(",", ":")).encode()


def traffic(seconds: float, factor: float, seed: int = 0) -> list[tuple[float, str, bytes]]:
    """(time s, relative topic, payload) of every message of ``seconds`` at ``factor`` ×
    the nominal rates, in time order."""
    rng = np.random.default_rng(seed)
    pool: dict[str, list[Any]] = {}
    out = []
    for topic, hz in NOMINAL_HZ.items():
        rate = hz * factor
        for seq in range(int(seconds * rate)):
            out.append((seq / rate, topic, _payload(topic, seq, rng, pool)))
    out.sort(key=lambda m: m[0])
    return out


# ---------------------------------------------------------------------------- recorder

_RECORDER = r"""
import sys
from propid.services.config import CommonConfig
from propid.services.recorder import Config, main
from propid.services.session import open_session

rig, ep, out = sys.argv[1:4]
common = CommonConfig(rig=rig, listen=[ep])
with open_session(common) as s:
    cfg = Config(common=common, out=out, health_period_s=0.02, exclude=["health/recorder"])
    code = main(cfg, s)
sys.exit(code)
"""


class _Health:
    """Latest recorder health counts (callback only stores)."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}
        self.cond = threading.Condition()

    def on_sample(self, sample: Any) -> None:
        with self.cond:
            self.counts = json.loads(sample.payload.to_bytes())["counts"]
            self.cond.notify_all()

    def wait(self, pred, timeout: float) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: bool(self.counts) and pred(self.counts), timeout)


def _publish(pubs: dict[str, Any], msgs: list[tuple[float, str, bytes]], paced: bool) -> float:
    """Publish (paced on the message times, or as fast as possible); the start time."""
    tick = threading.Event()
    t0 = time.monotonic()
    for t, topic, data in msgs:
        if paced:
            delay = t0 + t - time.monotonic()
            if delay > 0.002:
                tick.wait(delay)
        pubs[topic].put(data)
    return t0


def bench_recorder(seconds: float = 3.0, factor: float = 10.0, paced: bool = True) -> dict:
    """Archive ``seconds`` of traffic at ``factor`` × nominal through a recorder process."""
    msgs = traffic(seconds, factor)
    total, nbytes = len(msgs), sum(len(m[2]) for m in msgs)
    rig, ep = "bench", f"tcp/127.0.0.1:{free_port()}"
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "archive"
        log = open(Path(tmp) / "recorder.log", "wb")  # noqa: SIM115 - closed below
        proc = subprocess.Popen(
            [sys.executable, "-c", _RECORDER, rig, ep, str(out)], stdout=log, stderr=log
        )
        try:
            with open_session(CommonConfig(rig=rig, connect=[ep])) as s:
                health = _Health()
                sub = s.declare_subscriber(key(rig, "health/recorder"), health.on_sample)
                if not health.wait(lambda c: True, timeout=60):
                    raise RuntimeError("recorder did not start")
                pubs = {t: declare_publisher(s, key(rig, t)) for t in NOMINAL_HZ}
                deadline = time.monotonic() + 10
                while not all(p.matching_status.matching for p in pubs.values()):
                    if time.monotonic() > deadline:
                        raise RuntimeError("recorder subscriber not matched")
                    threading.Event().wait(0.01)
                base = health.counts.get("written", 0)
                t0 = _publish(pubs, msgs, paced)
                health.wait(lambda c: c["written"] - base >= total, timeout=120)
                t1 = time.monotonic()
                drops = health.counts.get("drops", 0)
                for p in pubs.values():
                    p.undeclare()
                sub.undeclare()
            proc.send_signal(signal.SIGTERM)
            proc.wait(60)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)
            log.close()
        if proc.returncode != 0:
            sys.stderr.write((Path(tmp) / "recorder.log").read_text())
        archived = sum(1 for _ in iter_messages([out]))
        files = len(list(out.glob("*.mcap")))
    dt = t1 - t0
    return {
        "messages": total,
        "payload_mb": nbytes / MB,
        "seconds": dt,
        "msgs_per_s": archived / dt,
        "mb_per_s": nbytes * archived / total / MB / dt,
        "lost": total - archived,
        "drops": drops,
        "files": files,
        "offered_msgs_per_s": total / seconds if paced else float("nan"),
    }


# ---------------------------------------------------------------------------- replay


def _nominal_archive(folder: Path, seconds: float) -> tuple[int, float]:
    """``seconds`` of nominal-rate traffic recorded with their nominal log times."""
    w = ArchiveWriter(folder, "bench", start_ns=_T0)
    msgs = traffic(seconds, 1.0, seed=1)
    for t, topic, data in msgs:
        w.write(key("bench", topic), data, _T0 + int(t * 1e9))
    w.close()
    return len(msgs), msgs[-1][0] - msgs[0][0]


class _Counter:
    def __init__(self) -> None:
        self.n = 0
        self.cond = threading.Condition()

    def on_sample(self, sample: Any) -> None:
        with self.cond:
            self.n += 1
            if self.n % 256 == 0:
                self.cond.notify_all()

    def wait(self, n: int, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self.cond:
            while self.n < n:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self.cond.wait(min(left, 0.01))
        return True


def bench_replay(seconds: float = 30.0) -> dict:
    """Replay ``seconds`` of nominal traffic as fast as possible into a subscriber."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        total, span = _nominal_archive(Path(tmp), seconds)
        with (
            open_session(CommonConfig(rig="bench", listen=[ep])) as rx,
            open_session(CommonConfig(rig="bench", connect=[ep])) as tx,
        ):
            counter = _Counter()
            sub = rx.declare_subscriber("propid/bench/**", counter.on_sample)
            cfg = ReplayConfig(
                common=CommonConfig(rig="bench"),
                files=[tmp],
                speed="max",
                exclude=[],
                wait_match_s=5.0,
            )
            t0 = time.monotonic()
            stats = replay_run(cfg, tx)
            ok = counter.wait(total, timeout=120)
            wall = time.monotonic() - t0
            sub.undeclare()
    return {
        "messages": total,
        "published": stats.published,
        "received": counter.n,
        "complete": ok,
        "span_s": span,
        "wall_s": wall,
        "speedup": span / wall,
    }


# ---------------------------------------------------------------------------- latency


def _wait_alive(session: Any, rig: str, names: list[str], timeout: float) -> None:
    from propid.services.health import list_alive

    deadline = time.monotonic() + timeout
    while not set(names) <= set(list_alive(session, rig, timeout_s=0.5)):
        if time.monotonic() > deadline:
            raise RuntimeError(f"{names} not alive after {timeout} s")


def bench_latency(seconds: float = 10.0, seed: int = 0) -> dict[str, Any]:
    """Raw block publication → segmenter state arrival over real processes (module doc)."""
    from propid.core.sim.trial import TrialConfig, run_trial
    from propid.core.stream.decimate import Decimator

    blocks = []
    for raw, _truth in run_trial(TrialConfig(seed=seed)):
        blocks.append(raw)
        if len(blocks) * raw.n * raw.period_ns >= seconds * 1e9:
            break
    payloads = [codec.encode_raw_block(b) for b in blocks]
    starts = np.array([b.stamp_ns for b in blocks], dtype=np.int64)
    period_s = blocks[0].n * blocks[0].period_ns * 1e-9
    delay_ns = Decimator().delay_ns
    dec = Decimator()
    n_expected = sum(len(dec.update(b)) for b in blocks)
    port = free_port()
    rig = "benchlat"
    env = {k: v for k, v in os.environ.items() if not k.startswith("PROPID_")}
    env |= {"PROPID_COMMON_RIG": rig, "PROPID_COMMON_PORT": str(port)}
    procs = []
    with tempfile.TemporaryDirectory() as tmp:
        logs = []
        for name in ("decimator", "segmenter"):
            log = open(Path(tmp) / f"{name}.log", "wb")  # noqa: SIM115 - closed below
            logs.append(log)
            procs.append(
                subprocess.Popen(
                    [sys.executable, "-m", "propid.services.cli", name],
                    env=env,
                    stdin=subprocess.DEVNULL,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                )
            )
        own = CommonConfig(rig=rig, connect=[f"tcp/127.0.0.1:{port}"], listen=["tcp/127.0.0.1:0"])
        arrivals: list[tuple[int, bytes]] = []
        done = threading.Condition()

        def on_state(sample: Any) -> None:
            t = time.perf_counter_ns()
            with done:
                arrivals.append((t, sample.payload.to_bytes()))
                done.notify_all()

        try:
            with open_session(own) as s:
                sub = s.declare_subscriber(key(rig, "ident/state"), on_state)
                _wait_alive(s, rig, ["decimator", "segmenter"], 30.0)
                pub = declare_publisher(s, key(rig, "teleop/raw"))
                deadline = time.monotonic() + 30
                while not pub.matching_status.matching and time.monotonic() < deadline:
                    time.sleep(0.01)
                sent = np.zeros(len(payloads), dtype=np.int64)
                t0 = time.perf_counter()
                for k, p in enumerate(payloads):
                    due = t0 + k * period_s
                    while (now := time.perf_counter()) < due:
                        time.sleep(min(due - now, 0.002))
                    sent[k] = time.perf_counter_ns()
                    pub.put(p)
                with done:
                    done.wait_for(lambda: len(arrivals) >= n_expected, timeout=30)
                sub.undeclare()
                pub.undeclare()
        finally:
            for p in procs:
                p.send_signal(signal.SIGTERM)
            for p in procs:
                try:
                    p.wait(15)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(5)
            for log in logs:
                log.close()
    lat = []
    for t, payload in arrivals:
        stamp = json.loads(payload)["stamp_ns"]
        k = int(np.searchsorted(starts, stamp + delay_ns, side="right")) - 1
        if 0 <= k < len(sent):
            lat.append((t - sent[k]) * 1e-6)
    a = np.array(lat) if lat else np.array([np.nan])
    return {
        "states": len(arrivals),
        "expected": n_expected,
        "p50_ms": float(np.percentile(a, 50)),
        "p99_ms": float(np.percentile(a, 99)),
        "max_ms": float(a.max()),
    }


# ---------------------------------------------------------------------------- main


def figures(
    seconds: float, replay_seconds: float, latency_seconds: float = 10.0
) -> Iterator[tuple[str, Any]]:
    lat = bench_latency(latency_seconds)
    yield "latency_ms_p50", round(lat["p50_ms"], 3)
    yield "latency_ms_p99", round(lat["p99_ms"], 3)
    yield "latency_ms_max", round(lat["max_ms"], 3)
    yield "latency_states", f"{lat['states']}/{lat['expected']}"
    rec = bench_recorder(seconds, 10.0, paced=True)
    yield "recorder_msgs_per_s", round(rec["msgs_per_s"], 1)
    yield "recorder_mb_per_s", round(rec["mb_per_s"], 2)
    yield "lost", rec["lost"]
    yield "recorder_drops", rec["drops"]
    yield "recorder_offered_msgs_per_s", round(rec["offered_msgs_per_s"], 1)
    cap = bench_recorder(seconds, 10.0, paced=False)
    yield "recorder_capacity_msgs_per_s", round(cap["msgs_per_s"], 1)
    yield "recorder_capacity_mb_per_s", round(cap["mb_per_s"], 2)
    yield "capacity_lost", cap["lost"]
    rep = bench_replay(replay_seconds)
    yield "replay_speedup", round(rep["speedup"], 1)
    yield "replay_messages", rep["received"]
    yield "replay_complete", rep["complete"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="recorder run (wall s)")
    ap.add_argument("--replay-seconds", type=float, default=30.0, help="archive span (s)")
    ap.add_argument("--latency-seconds", type=float, default=10.0, help="trial s, paced")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    out = {}
    for name, value in figures(a.seconds, a.replay_seconds, a.latency_seconds):
        out[name] = value
        if not a.json:
            print(f"{name}: {value}", flush=True)
    if a.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())

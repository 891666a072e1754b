"""Fault injection on loopback: what a careful operator would try, measured.

    python bench/faults.py [--only crafted,stall,outage,restart] [--stall-s 10] [--outage-s 3]

Real processes (``python -m propid.services.cli ...``) on a loopback port of their own, a rig
name of their own, multicast scouting off; every process started is stopped by its PID. Prints,
one per line:

* ``crafted_inputs_crashes``: processes (decimator, segmenter, recorder) that exited after a
  barrage of crafted payloads on ``teleop/raw``, ``teleop/sample`` and ``health/*`` (400-digit
  integers, stamps of 10^30 and 2^63, forged seq, 1e300 values, NaN, non-UTF-8, deep nesting,
  a 50 MB payload ...);
* ``recorder_stall_controller_rate_ratio``: with the recorder SIGSTOPped for ``--stall-s``,
  the smaller of (raw blocks, segmenter states) an independent subscriber received during the
  stall over the nominal count (100 blocks/s, 50 states/s);
* ``router_outage_lost_s``: the processes are clients of a router (a Python Zenoh session in
  mode "router" on loopback) that goes away for ``--outage-s``; seconds of source time missing
  from the recorder's archive per second of outage;
* ``segmenter_restart_estimate_rel_change``: the segmenter SIGKILLed mid-trial and started
  again; the largest relative difference between its final estimates and those of the
  uninterrupted reference run of the same trial (``nan`` when it published none).

Speed figures from a shared machine are indicative only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

from propid.core.stream.raw import RAW_FIELDS

SERVICES = [sys.executable, "-m", "propid.services.cli"]


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Proc:
    """One service process, output to a file, stopped by its PID."""

    def __init__(
        self,
        args: list[str],
        env: dict[str, str],
        log: Path,
        preexec: Callable[[], None] | None = None,
    ) -> None:
        self.args = args
        self.log = log
        self._out = log.open("wb")
        self.err_log = log.with_suffix(".err")
        self._err = self.err_log.open("wb")
        self.p = subprocess.Popen(
            [*SERVICES, *args],
            env=env,
            stdout=self._out,
            stderr=self._err,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            preexec_fn=preexec,
        )

    @property
    def pid(self) -> int:
        return self.p.pid

    def alive(self) -> bool:
        return self.p.poll() is None

    def signal(self, sig: int) -> None:
        if self.alive():
            os.kill(self.p.pid, sig)

    def stop(self, timeout: float = 15.0) -> int:
        if self.alive():
            os.kill(self.p.pid, signal.SIGCONT)
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
        rc = int(self.p.wait(5))
        self._out.close()
        self._err.close()
        return rc

    def output(self) -> str:
        """What it printed on stdout."""
        return self.log.read_text(errors="replace")

    def errors(self) -> str:
        """What it wrote on stderr (its log)."""
        return self.err_log.read_text(errors="replace")


class Rig:
    """Processes of one rig on one loopback port (peer mesh, or clients of a router)."""

    def __init__(self, workdir: Path, *, client_of: int | None = None) -> None:
        self.workdir = workdir
        self.rig = "f" + uuid.uuid4().hex[:10]
        self.port = client_of or free_port()
        self.env = {k: v for k, v in os.environ.items() if not k.startswith("PROPID_")}
        self.env.update(PROPID_COMMON_RIG=self.rig, PROPID_COMMON_PORT=str(self.port))
        if client_of is not None:
            self.env.update(
                PROPID_COMMON_MODE="client",
                PROPID_COMMON_CONNECT=f"tcp/127.0.0.1:{client_of}",
            )
        self.procs: list[Proc] = []

    def start(
        self, *args: str, name: str | None = None, preexec: Callable[[], None] | None = None
    ) -> Proc:
        log = self.workdir / f"{name or args[0]}-{len(self.procs)}.log"
        p = Proc(list(args), self.env, log, preexec)
        self.procs.append(p)
        return p

    def stop_all(self) -> dict[str, int]:
        return {f"{p.args[0]}-{i}": p.stop() for i, p in reversed(list(enumerate(self.procs)))}

    def session(self) -> zenoh.Session:
        c = zenoh.Config()
        c.insert_json5("mode", '"client"' if "PROPID_COMMON_MODE" in self.env else '"peer"')
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{self.port}"]))
        c.insert_json5(
            "connect/timeout_ms", "-1" if "PROPID_COMMON_MODE" not in self.env else "10000"
        )
        c.insert_json5("listen/endpoints", json.dumps(["tcp/127.0.0.1:0"]))
        return zenoh.open(c)


class Monitor:
    """Counts what arrives under the rig (arrival wall times per topic) and keeps the latest
    health report of every process."""

    def __init__(self, session: zenoh.Session, rig: str) -> None:
        #: The monitor's session: open before the processes start, so every process's
        #: subscriptions have reached it by the time its health has (publish through it).
        self.session = session
        self.rig = rig
        self.lock = threading.Lock()
        self.times: dict[str, list[float]] = {}
        self.health: dict[str, dict[str, Any]] = {}
        self.estimates: list[dict[str, Any]] = []
        self.statuses: dict[str, set[str]] = {}
        self._sub = session.declare_subscriber(f"propid/{rig}/**", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        rel = str(sample.key_expr).split("/", 2)[2]
        now = time.monotonic()
        with self.lock:
            self.times.setdefault(rel, []).append(now)
            if rel.startswith("health/") or rel == "ident/estimates":
                try:
                    d = json.loads(sample.payload.to_bytes())
                except ValueError:
                    return
                if rel == "ident/estimates":
                    self.estimates.append(d)
                else:
                    self.health[rel[7:]] = d
                    self.statuses.setdefault(rel[7:], set()).add(str(d.get("status")))

    def counts(self, process: str) -> dict[str, int]:
        """The latest health counts of ``process`` ({} before its first report)."""
        with self.lock:
            return dict(self.health.get(process, {}).get("counts", {}))

    def count(self, rel: str, t0: float, t1: float) -> int:
        with self.lock:
            return sum(1 for t in self.times.get(rel, []) if t0 <= t < t1)

    def wait(self, pred: Callable[[], bool], timeout: float) -> bool:
        tick = threading.Event()
        deadline = time.monotonic() + timeout
        while not pred():
            if time.monotonic() > deadline:
                return False
            tick.wait(0.05)
        return True

    def close(self) -> None:
        self._sub.undeclare()


def _pipeline(
    rig: Rig,
    out: Path,
    *,
    trials: int = 0,
    extra: tuple[str, ...] = (),
    segmenter: tuple[str, ...] = (),
) -> None:
    rig.start("record", "--out", str(out), name="recorder")
    rig.start("decimator")
    rig.start("segmenter", *segmenter)
    rig.start(
        "controller",
        "--speed",
        "1",
        "--trials",
        str(trials),
        "--set",
        "controller.pacing=sleep",
        "--set",
        'controller.wait_for=["decimator","segmenter","recorder"]',
        *extra,
    )


# ---------------------------------------------------------------------------- crafted


def crafted_payloads() -> list[tuple[str, bytes]]:
    """(topic suffix, payload) of the barrage: each refused with a reason, none fatal."""
    good = {
        "stamp_ns": 1_000_000_000,
        "seq": 5,
        **dict.fromkeys(("x", "y", "theta", "vx", "vy", "omega", "fx", "fy", "torque"), 0.0),
        "switch": False,
    }
    raw = {
        "stamp_ns": 1_000_000_000,
        "seq": 5,
        "period_ns": 100_000,
        "n": 2,
        "columns": {k: [0.0, 0.0] for k in RAW_FIELDS},
        "switch": [False, False],
    }
    big = "1" * 400
    out: list[tuple[str, bytes]] = []
    s = json.dumps(good)
    out += [
        ("teleop/sample", s.replace('"x": 0.0', f'"x": {big}').encode()),
        (
            "teleop/sample",
            s.replace('"stamp_ns": 1000000000', '"stamp_ns": ' + "1" + "0" * 30).encode(),
        ),
        ("teleop/sample", s.replace('"stamp_ns": 1000000000', f'"stamp_ns": {2**63}').encode()),
        ("teleop/sample", s.replace('"stamp_ns": 1000000000', f'"stamp_ns": {2**63 - 1}').encode()),
        ("teleop/sample", s.replace('"seq": 5', f'"seq": {2**64 - 3334}').encode()),
        ("teleop/sample", s.replace('"seq": 5', f'"seq": {2**62}').encode()),
        ("teleop/sample", s.replace('"fx": 0.0', '"fx": 1e300').encode()),
        ("teleop/sample", s.replace('"fx": 0.0', '"fx": 1e999').encode()),
        ("teleop/sample", s.replace('"fx": 0.0', '"fx": NaN').encode()),
        ("teleop/sample", s.replace('"fx": 0.0', '"fx": 999999.0').encode()),
        ("teleop/sample", b"\xff\xfe\x00"),
        ("teleop/sample", b"[" * 200_000),
        ("teleop/sample", b'{"a":' * 50_000),
        ("teleop/sample", b'"' + b"x" * (50 * 2**20) + b'"'),
    ]
    r = json.dumps(raw)
    out += [
        (
            "teleop/raw",
            r.replace('"stamp_ns": 1000000000', '"stamp_ns": ' + "1" + "0" * 30).encode(),
        ),
        ("teleop/raw", r.replace('"stamp_ns": 1000000000', f'"stamp_ns": {2**63 - 1}').encode()),
        ("teleop/raw", r.replace('"seq": 5', f'"seq": {2**64 - 3334}').encode()),
        ("teleop/raw", r.replace('"fx": [0.0, 0.0]', f'"fx": [0.0, {big}]').encode()),
        ("teleop/raw", r.replace('"fx": [0.0, 0.0]', '"fx": [0.0, 1e300]').encode()),
        ("teleop/raw", r.replace('"n": 2', '"n": 100000000000').encode()),
        ("teleop/raw", r.replace('"period_ns": 100000', f'"period_ns": {2**63 - 1}').encode()),
    ]
    out += [
        ("health/fake", b'{"stamp_ns": ' + big.encode() + b"}"),
        ("ident/estimates", b'{"seq": ' + big.encode() + b"}"),
    ]
    return out


def crafted(workdir: Path) -> dict[str, Any]:
    rig = Rig(workdir / "crafted")
    rig.workdir.mkdir(parents=True, exist_ok=True)
    procs = {
        "recorder": rig.start("record", "--out", str(rig.workdir / "archive"), name="recorder"),
        "decimator": rig.start("decimator"),
        "segmenter": rig.start("segmenter"),
    }
    s = rig.session()
    mon = Monitor(s, rig.rig)
    try:
        mon.wait(lambda: all(p in mon.health for p in procs), 30)
        pubs: dict[str, Any] = {}
        for _rep in range(3):
            for topic, payload in crafted_payloads():
                pub = pubs.get(topic) or pubs.setdefault(
                    topic, s.declare_publisher(f"propid/{rig.rig}/{topic}")
                )
                pub.put(payload)
        time.sleep(3.0)  # let them chew (a bench, not a test)
        crashes = sum(not p.alive() for p in procs.values())
        bad = {
            n: {k: v for k, v in mon.health.get(n, {}).get("counts", {}).items() if "bad" in k}
            for n in procs
        }
    finally:
        mon.close()
        s.close()
        rig.stop_all()
    return {"crashes": crashes, "bad_counts": bad}


# ---------------------------------------------------------------------------- stall


def recorder_stall(workdir: Path, stall_s: float) -> dict[str, Any]:
    rig = Rig(workdir / "stall")
    rig.workdir.mkdir(parents=True, exist_ok=True)
    _pipeline(rig, rig.workdir / "archive")
    s = rig.session()
    mon = Monitor(s, rig.rig)
    try:
        ok = mon.wait(lambda: len(mon.times.get("ident/state", [])) > 100, 60)
        assert ok, "pipeline did not start"
        time.sleep(2.0)
        rec = rig.procs[0]
        t0 = time.monotonic()
        rec.signal(signal.SIGSTOP)
        time.sleep(stall_s)
        t1 = time.monotonic()
        rec.signal(signal.SIGCONT)
        time.sleep(6.0)
        raw = mon.count("teleop/raw", t0, t1)
        state = mon.count("ident/state", t0, t1)
        series = {
            k: [
                mon.count(k, t0 + 0.5 * i, t0 + 0.5 * (i + 1))
                for i in range(-4, int(stall_s * 2) + 8)
            ]
            for k in ("teleop/raw", "ident/state")
        }
        health = dict(mon.health)
    finally:
        mon.close()
        s.close()
        rcs = rig.stop_all()
    dur = t1 - t0
    return {
        "raw_ratio": raw / (100 * dur),
        "state_ratio": state / (50 * dur),
        "recorder_status_after": health.get("recorder", {}).get("status"),
        "recorder_last_error": health.get("recorder", {}).get("last_error"),
        "exit_codes": rcs,
        "series_per_half_s": series,
    }


# ---------------------------------------------------------------------------- outage


def open_router(port: int) -> zenoh.Session:
    """A Zenoh router on ``tcp/127.0.0.1:port`` (a Python session in mode "router")."""
    c = zenoh.Config()
    c.insert_json5("mode", '"router"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    return zenoh.open(c)


def archived_raw(out: Path, rig: str) -> list[tuple[int, int]]:
    """(stamp_ns, end_ns) of every raw block in the archive, by stamp."""
    from propid.services.archive import iter_messages

    got = []
    for m in iter_messages([out]):
        if m.topic == f"propid/{rig}/teleop/raw":
            d = json.loads(m.data)
            got.append((d["stamp_ns"], d["stamp_ns"] + d["n"] * d["period_ns"]))
    return sorted(set(got))


def missing_source_s(blocks: list[tuple[int, int]]) -> float:
    """Seconds of source time between the first and last block that no block covers."""
    lost = 0
    for (_, end), (stamp, _) in zip(blocks, blocks[1:], strict=False):
        lost += max(0, stamp - end)
    return lost * 1e-9


def router_outage(workdir: Path, outage_s: float) -> dict[str, Any]:
    port = free_port()
    router = open_router(port)
    rig = Rig(workdir / "outage", client_of=port)
    rig.workdir.mkdir(parents=True, exist_ok=True)
    out = rig.workdir / "archive"
    _pipeline(rig, out, trials=1, extra=("--set", "controller.max_trial_s=40"))
    s = rig.session()
    mon = Monitor(s, rig.rig)
    statuses: dict[str, set[str]] = {}
    try:
        ok = mon.wait(lambda: len(mon.times.get("ident/state", [])) > 100, 60)
        assert ok, "pipeline did not start"
        time.sleep(2.0)
        router.close()
        time.sleep(outage_s)
        router = open_router(port)
        deadline = time.monotonic() + 15
        while time.monotonic() < deadline:
            with mon.lock:
                for n, h in mon.health.items():
                    statuses.setdefault(n, set()).add(h.get("status", "?"))
            time.sleep(0.2)
        health = dict(mon.health)
    finally:
        mon.close()
        s.close()
        rcs = rig.stop_all()
        router.close()
    blocks = archived_raw(out, rig.rig)
    lost = missing_source_s(blocks)
    return {
        "lost_source_s": lost,
        "lost_per_outage_s": lost / outage_s,
        "blocks_archived": len(blocks),
        "statuses_seen": {k: sorted(v) for k, v in statuses.items()},
        "controller_counts": health.get("controller", {}).get("counts"),
        "exit_codes": rcs,
    }


# ---------------------------------------------------------------------------- restart


def rel_change(a: dict[str, Any], b: dict[str, Any]) -> float:
    """Largest |a − b| / |b| over the properties both estimate (inf when keys differ)."""
    if sorted(a) != sorted(b):
        return math.inf
    worst = 0.0
    for k in b:
        ref = b[k]["value"]
        worst = max(worst, abs(a[k]["value"] - ref) / max(abs(ref), 1e-12))
    return worst


def segmenter_restart(workdir: Path, kill_after_s: float = 8.0) -> dict[str, Any]:
    from propid.core.ident.identify import identify
    from propid.core.stream.messages import decode_sample
    from propid.services.archive import iter_messages

    rig = Rig(workdir / "restart")
    rig.workdir.mkdir(parents=True, exist_ok=True)
    out = rig.workdir / "archive"
    ckpt = ("--set", f"segmenter.checkpoint={rig.workdir / 'segmenter.npz'}")
    _pipeline(rig, out, trials=1, extra=("--set", "controller.max_trial_s=40"), segmenter=ckpt)
    s = rig.session()
    mon = Monitor(s, rig.rig)
    try:
        ok = mon.wait(lambda: len(mon.times.get("ident/state", [])) > 50 * kill_after_s, 90)
        assert ok, "pipeline did not start"
        seg = rig.procs[2]
        seg.signal(signal.SIGKILL)
        seg.p.wait(5)
        t_kill = time.monotonic()
        rig.start("segmenter", *ckpt, name="segmenter-restarted")
        controller = rig.procs[3]
        controller.p.wait(120)
        time.sleep(3.0)  # the last refinement
        downtime = (
            min((t for t in mon.times.get("ident/state", []) if t > t_kill), default=math.nan)
            - t_kill
        )
        last = [m for m in mon.estimates if m.get("trial") == 0]
    finally:
        mon.close()
        s.close()
        rcs = rig.stop_all()
    samples = [
        decode_sample(m.data)
        for m in iter_messages([out])
        if m.topic == f"propid/{rig.rig}/teleop/sample"
    ]
    ref = identify(samples).estimates
    final = last[-1] if last else {}
    return {
        "rel_change": rel_change(final.get("chained", {}), ref) if final else math.nan,
        "complete": final.get("complete"),
        "resumed": final.get("resumed"),
        "gaps": final.get("gaps"),
        "downtime_s": downtime,
        "samples": len(samples),
        "exit_codes": rcs,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default="crafted,stall,outage,restart")
    ap.add_argument("--stall-s", type=float, default=10.0)
    ap.add_argument("--outage-s", type=float, default=3.0)
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args(argv)
    only = set(args.only.split(","))
    with tempfile.TemporaryDirectory(prefix="propid-faults-") as tmp:
        work = Path(tmp)
        if "crafted" in only:
            r = crafted(work)
            if args.verbose:
                print(json.dumps(r), file=sys.stderr)
            print(f"crafted_inputs_crashes: {r['crashes']}", flush=True)
        if "stall" in only:
            r = recorder_stall(work, args.stall_s)
            if args.verbose:
                print(json.dumps(r), file=sys.stderr)
            ratio = min(r["raw_ratio"], r["state_ratio"])
            print(f"recorder_stall_controller_rate_ratio: {ratio:.4f}", flush=True)
        if "outage" in only:
            r = router_outage(work, args.outage_s)
            if args.verbose:
                print(json.dumps(r), file=sys.stderr)
            print(f"router_outage_lost_s: {r['lost_per_outage_s']:.3f}", flush=True)
        if "restart" in only:
            r = segmenter_restart(work)
            if args.verbose:
                print(json.dumps(r), file=sys.stderr)
            print(f"segmenter_restart_estimate_rel_change: {r['rel_change']:.3g}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

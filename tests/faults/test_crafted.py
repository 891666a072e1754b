"""Fault suite, hostile input: crafted payloads, forged seq, oversized payloads, a query flood.

Real processes on a loopback port of their own; every wait is bounded and waits on health
reports, never on a fixed sleep.
"""

from __future__ import annotations

import json
import threading
import time
from typing import Any

import numpy as np
import propid_bench_faults as faults  # loaded by conftest.py from bench/faults.py
import pytest
import zenoh

pytestmark = pytest.mark.faults


def _raw_payload(seq: int, stamp_ns: int, n: int = 100, rng: Any = None) -> bytes:
    from propid.core.stream.raw import RAW_FIELDS

    rng = rng or np.random.default_rng(seq)
    cols = {k: (0.01 * rng.standard_normal(n)).tolist() for k in RAW_FIELDS}
    d = {"stamp_ns": stamp_ns, "seq": seq, "period_ns": 100_000, "n": n, "columns": cols}
    d["switch"] = [False] * n
    return json.dumps(d).encode()


def _rss_kib(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise AssertionError(f"no VmRSS for {pid}")


def _steady_rss_kib(monitor: Any, pid: int) -> int:
    """The process's RSS (KiB) once it has stayed within 1 % for 1 s (waited on, at most
    20 s): a service finishing its start-up on a loaded machine still grows for a while,
    and memory that "returns" must return to where it was at rest."""
    seen: list[tuple[float, int]] = []

    def steady() -> bool:
        now = time.monotonic()
        seen.append((now, _rss_kib(pid)))
        recent = [r for t, r in seen if t >= now - 1.0]
        return seen[0][0] <= now - 1.0 and max(recent) <= 1.01 * min(recent)

    monitor.wait(steady, 20)
    return seen[-1][1]


def _pubs(session: zenoh.Session, rig: str) -> dict[str, Any]:
    return {
        t: _pub(session, f"propid/{rig}/{t}")
        for t in ("teleop/sample", "teleop/raw", "health/fake", "ident/estimates")
    }


def _pub(session: zenoh.Session, key: str) -> Any:
    """A reliable, blocking publisher: the test's hostile input must arrive to count."""
    return session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)


def test_crafted_inputs_never_kill_a_process(frig: Any, monitor: Any) -> None:
    procs = {
        "recorder": frig.start("record", "--out", str(frig.workdir / "a"), name="recorder"),
        "decimator": frig.start("decimator"),
        "segmenter": frig.start("segmenter"),
    }
    assert monitor.wait(lambda: all(p in monitor.health for p in procs), 30)
    s = monitor.session  # open before the processes started: it knows their subscriptions
    pubs = _pubs(s, frig.rig)
    crafted = faults.crafted_payloads()
    for _ in range(2):
        for topic, payload in crafted:
            pubs[topic].put(payload)
    n_sample = 2 * sum(t == "teleop/sample" for t, _ in crafted)
    n_raw = 2 * sum(t == "teleop/raw" for t, _ in crafted)

    def handled() -> bool:
        seg, dec = monitor.counts("segmenter"), monitor.counts("decimator")
        return (
            seg.get("samples", 0) + seg.get("dropped", 0) >= n_sample
            and dec.get("received", 0) >= n_raw
        )

    assert monitor.wait(handled, 60), (monitor.counts("segmenter"), monitor.counts("decimator"))
    assert {n: p.alive() for n, p in procs.items()} == dict.fromkeys(procs, True)
    seg, dec = monitor.counts("segmenter"), monitor.counts("decimator")
    # every number out of range was refused at decode with a reason: none reached arithmetic
    assert seg.get("handler_error", 0) == 0 and dec.get("handler_error", 0) == 0
    assert seg["bad_sample"] >= 2 * 9  # 400 digits, 10^30, 2^63, 2^64 seq, 1e300, 1e999, NaN, ...
    assert dec["bad_raw_block"] >= 2 * 4
    assert seg["seq_gaps"] <= 2 * 10  # forged seq values cost outliers, not 10^18 gaps
    assert dec["raw_missing_blocks"] == 0
    rcs = {n: p.stop() for n, p in procs.items()}
    assert rcs["segmenter"] == 0 and rcs["decimator"] == 0
    assert "Traceback" not in procs["segmenter"].errors() + procs["decimator"].errors()


def test_forged_seq_costs_one_outlier_not_a_gap(frig: Any, monitor: Any) -> None:
    rec = frig.start("record", "--out", str(frig.workdir / "a"), name="recorder")
    dec = frig.start("decimator")
    assert monitor.wait(lambda: {"recorder", "decimator"} <= set(monitor.health), 30)
    # through the monitor's session: both subscriptions reached it with their health (a
    # session opened now could publish before it knows them, and lose the first blocks)
    pub = _pub(monitor.session, f"propid/{frig.rig}/teleop/raw")
    try:
        for i in range(60):
            pub.put(_raw_payload(i, i * 10_000_000))
            if i == 30:  # a forged block: seq 2^62 (and 2^64 - 3334, refused at decode)
                pub.put(_raw_payload(2**62, 31 * 10_000_000))
                pub.put(_raw_payload(2**64 - 3334, 31 * 10_000_000))
        ok = monitor.wait(lambda: monitor.counts("decimator").get("received", 0) >= 62, 30)
        assert ok, monitor.counts("decimator")
        assert monitor.wait(lambda: monitor.counts("recorder").get("received", 0) >= 62, 30)
    finally:
        pub.undeclare()
    d, r = monitor.counts("decimator"), monitor.counts("recorder")
    assert (d["raw_missing_blocks"], d["raw_seq_outliers"], d["bad_raw_block"]) == (0, 1, 1)
    assert d["raw_seq_gaps"] == 0 and d["seq_skipped"] == 0
    assert (r["seq_gaps"], r["seq_outliers"]) == (0, 1)
    assert rec.alive() and dec.alive()


def test_oversized_payloads_are_refused_and_memory_returns(frig: Any, monitor: Any) -> None:
    seg = frig.start("segmenter")
    assert monitor.wait(lambda: "segmenter" in monitor.health, 30)
    s = monitor.session  # open before the processes started: it knows their subscriptions
    pub = _pub(s, f"propid/{frig.rig}/teleop/sample")
    pub.put(b'{"warm": 1}')
    assert monitor.wait(lambda: monitor.counts("segmenter").get("bad_sample", 0) >= 1, 30)
    before = _steady_rss_kib(monitor, seg.pid)
    for _ in range(3):
        pub.put(b'"' + b"x" * (50 * 2**20) + b'"')
    ok = monitor.wait(lambda: monitor.counts("segmenter").get("oversized", 0) >= 3, 60)
    assert ok, monitor.counts("segmenter")
    # memory returns: RSS back within 10 % of before (waited on, bounded)
    back = monitor.wait(lambda: _rss_kib(seg.pid) <= 1.10 * before, 30)
    after = _rss_kib(seg.pid)
    assert back, f"RSS {before} KiB before, {after} KiB after 3 x 50 MB refused"
    assert seg.alive()
    assert "exceeds the" in json.dumps(monitor.health["segmenter"])  # the reason, in health


def test_query_flood_answers_or_counts_every_query(frig: Any, monitor: Any) -> None:
    frig.start("segmenter")
    assert monitor.wait(lambda: "segmenter" in monitor.health, 30)
    s = monitor.session  # open before the processes started: it knows their subscriptions
    ok = 0
    lock = threading.Lock()
    done = threading.Semaphore(0)
    n = 2000

    def on_reply(reply: zenoh.Reply) -> None:
        nonlocal ok
        if reply.ok is not None:
            with lock:
                ok += 1

    for _ in range(n):
        s.get(
            f"propid/{frig.rig}/ident/estimates",
            zenoh.handlers.Callback(on_reply, lambda: done.release()),
            timeout=30.0,
        )
    for _ in range(n):
        assert done.acquire(timeout=60)
    assert monitor.wait(
        lambda: monitor.counts("segmenter").get("query_dropped", 0) + ok >= n, 10
    ), (ok, monitor.counts("segmenter"))
    dropped = monitor.counts("segmenter")["query_dropped"]
    assert ok + dropped == n  # every query answered, or counted as dropped in health
    if dropped:
        assert "degraded" in monitor.statuses["segmenter"]

"""Recorder: ArchiveWriter rotation, seq gaps, SIGKILL tolerance; the service over Zenoh."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import jsonschema
import pytest

from propid.core.errors import ConfigError
from propid.schemas import load_schema
from propid.services.archive import Salvage, is_finished, iter_messages, read_metadata
from propid.services.config import CommonConfig
from propid.services.recorder import (
    ArchiveWriter,
    Config,
    Recorder,
    SeqCounter,
    schema_name_for,
    topic_filter,
)
from propid.services.recover import recover_file
from propid.services.session import declare_publisher, key

T0 = 1_765_600_000 * 10**9
S = 10**9


def test_config_checks_name_the_key() -> None:
    Config()
    for kw, k in [
        ({"flush_s": 2.0}, "recorder.flush_s"),
        ({"flush_s": 0}, "recorder.flush_s"),
        ({"include": []}, "recorder.include"),
        ({"exclude": [""]}, "recorder.exclude"),
        ({"queue_size": 0}, "recorder.queue_size"),
        ({"max_file_mb": -1.0}, "recorder.max_file_mb"),
        ({"task_file": "/nonexistent.toml"}, "recorder.task_file"),
        ({"out": ""}, "recorder.out"),
    ]:
        with pytest.raises(ConfigError) as e:
            Config(**kw)
        assert e.value.key == k


def test_schema_mapping_and_filters() -> None:
    assert schema_name_for("propid/r/teleop/raw") == "raw_block"
    assert schema_name_for("propid/r/ident/events") == "event"
    assert schema_name_for("propid/r/health/decimator") == "health"
    assert schema_name_for("propid/r/ident/task") == ""
    keep = topic_filter(["teleop/*", "ident/**"], ["teleop/raw"])
    assert [keep(t) for t in ["teleop/sample", "teleop/raw", "ident/state", "health/x"]] == [
        True,
        False,
        True,
        False,
    ]


def test_rotation_by_duration_is_exact(tmp_path: Path) -> None:
    w = ArchiveWriter(tmp_path, "r", start_ns=T0, max_duration_ns=S)
    for i in range(30):  # 0.0 .. 2.9 s
        w.write("propid/r/x", b"{}", T0 + i * S // 10)
    w.close()
    assert [p.name for p in w.paths] == [f"r-20251213T042640Z-{i:04d}.mcap" for i in range(3)]
    counts = [sum(1 for _ in iter_messages([p])) for p in w.paths]
    assert counts == [10, 10, 10]
    assert all(is_finished(p) for p in w.paths)


def test_rotation_by_size_bounds_files(tmp_path: Path) -> None:
    w = ArchiveWriter(tmp_path, "r", start_ns=T0, max_bytes=20_000, chunk_size=4096)
    for i in range(100):
        w.write("propid/r/x", os.urandom(1000).hex().encode(), T0 + i)  # ~1 kB compressed
    w.close()
    sizes = [p.stat().st_size for p in w.paths]
    assert len(sizes) == 5  # 100 kB in files cut at 20 kB
    assert all(s < 20_000 + 4096 + 3000 for s in sizes)  # one chunk of overshoot at most
    assert sum(1 for _ in iter_messages([tmp_path])) == 100


def test_two_writers_started_in_the_same_second_do_not_collide(tmp_path: Path) -> None:
    a = ArchiveWriter(tmp_path, "r", start_ns=T0, max_duration_ns=S)
    b = ArchiveWriter(tmp_path, "r", start_ns=T0, max_duration_ns=S)
    for i in range(4):
        a.write("propid/r/a", b"{}", T0 + i * S)
        b.write("propid/r/b", b"{}", T0 + i * S)
    a.close()
    b.close()
    assert len(set(a.paths) | set(b.paths)) == 8
    assert sum(1 for _ in iter_messages([tmp_path])) == 8


def test_log_times_are_made_non_decreasing(tmp_path: Path) -> None:
    w = ArchiveWriter(tmp_path, "r", start_ns=T0)
    for t in [5, 3, 7, 6, 9]:
        w.write("propid/r/x", b"{}", T0 + t)
    w.close()
    assert [m.log_time_ns - T0 for m in iter_messages([tmp_path])] == [5, 5, 7, 7, 9]


def test_seq_gaps_and_resets() -> None:
    c = SeqCounter()
    for seq in [20, 21, 22, 25, 26, 0, 1, 3, 4]:
        c.update("a", json.dumps({"stamp_ns": 1, "seq": seq}).encode())
    c.update("b", b'{"seq": 10}')
    c.update("b", b'{"seq":12}')
    c.update("b", b'{"seq":13}')
    c.update("b", b"not json")
    c.update("b", b'{"seq": 123456789012345678901234567890}')  # 30 digits: not a seq
    assert c.gaps == {"a": 2 + 1, "b": 1}
    assert c.resets == {"a": 1}
    assert c.missing == 2 and c.total_gaps == 4


def test_forged_seq_costs_an_outlier_not_a_gap() -> None:
    c = SeqCounter()
    for seq in [0, 1, 2, 5 * 10**18, 3, 4]:
        c.update("a", b'{"seq": %d}' % seq)
    assert (c.total_gaps, c.resets, c.outliers) == (0, {}, 1)


_CHILD = r"""
import sys
from propid.services.recorder import ArchiveWriter
w = ArchiveWriter(sys.argv[1], "k", start_ns=1765600000 * 10**9, chunk_size=1 << 20)
i = 0
while True:
    w.write("propid/k/teleop/raw", b'{"seq": %d, "pad": "%s"}' % (i, b"x" * 200), 10**18 + i)
    i += 1
    if i % 100 == 0:
        w.flush()
        print(i, flush=True)
"""


@pytest.mark.processes
def test_sigkill_loses_only_the_unflushed_chunk(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(tmp_path)], stdout=subprocess.PIPE, text=True
    )
    try:
        acked = 0
        for line in proc.stdout:  # type: ignore[union-attr]
            acked = int(line)
            if acked >= 3000:
                break
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        proc.stdout.close()  # type: ignore[union-attr]
    (path,) = tmp_path.glob("*.mcap")
    assert not is_finished(path)
    got = [json.loads(m.data)["seq"] for m in iter_messages([path])]
    assert len(got) >= acked
    assert got == list(range(len(got)))  # a prefix, nothing corrupt
    rep = recover_file(path, tmp_path / "rec.mcap")
    assert rep.messages == len(got) and not rep.finished
    assert is_finished(tmp_path / "rec.mcap")
    assert [json.loads(m.data)["seq"] for m in iter_messages([tmp_path / "rec.mcap"])] == got


def _recorder(tmp_path: Path, rig: str = "r", **kw) -> Recorder:
    cfg = Config(common=CommonConfig(rig=rig), out=str(tmp_path / "out"), **kw)
    return Recorder(cfg, session=None)


def test_recorder_writes_and_flushes_without_stopping(tmp_path: Path) -> None:
    rec = _recorder(tmp_path, flush_s=0.05, exclude=["health/*"])
    rec.start(subscribe=False)
    try:
        for i in range(100):
            assert rec.enqueue("propid/r/teleop/sample", b'{"seq": %d}' % i)
        assert rec.wait_flushed(100, timeout=10)
        path = rec.writer.paths[0]
        assert not is_finished(path)  # still recording, yet readable
        assert len(list(Salvage(path).messages())) == 100
    finally:
        rec.stop()
    assert is_finished(path)
    h = rec.health()
    assert (h["received"], h["written"], h["drops"], h["seq_gaps"]) == (100, 100, 0, 0)
    meta = read_metadata([path])[0].data
    assert json.loads(meta["config"])["flush_s"] == 0.05 and meta["rig"] == "r"
    assert "[" in meta["task_file_text"] and meta["task_file"].endswith("peg_in_hole.toml")


def test_full_queue_counts_drops(tmp_path: Path) -> None:
    rec = _recorder(tmp_path, queue_size=5)  # writer thread not started: nothing drains
    results = [rec.enqueue("propid/r/x", b"{}") for _ in range(8)]
    assert results == [True] * 5 + [False] * 3
    assert rec.health()["drops"] == 3 and rec.health()["received"] == 8
    rec.stop()


class _FakeSample:
    def __init__(self, k: str, data: bytes) -> None:
        self.key_expr = k
        self.payload = type("P", (), {"to_bytes": lambda self_: data})()
        self.timestamp = None


def test_callback_filters_by_relative_topic(tmp_path: Path) -> None:
    rec = _recorder(tmp_path, include=["teleop/*", "ident/*"], exclude=["teleop/raw"])
    rec.start(subscribe=False)
    try:
        for t in ["teleop/raw", "teleop/sample", "ident/state", "health/x", "teleop/sample"]:
            rec.on_sample(_FakeSample(f"propid/r/{t}", b'{"seq": 1}'))
        rec.wait_idle()
    finally:
        rec.stop()
    got = [m.topic for m in iter_messages([tmp_path / "out"])]
    assert got == ["propid/r/teleop/sample", "propid/r/ident/state", "propid/r/teleop/sample"]
    assert rec.health()["filtered"] == 2
    assert rec.health()["seq_backwards"] == 1  # teleop/sample's seq did not increase


# ---------------------------------------------------------------------------- over Zenoh

#: Nominal rates (messages/s) of docs/design.md's topics; the test runs them at 10×.
NOMINAL = {"teleop/raw": 100, "sim/truth": 100, "teleop/sample": 50, "ident/state": 50}


def _raw_payload(seq: int) -> bytes:
    cols = {f"c{j}": [0.001 * (seq + i) for i in range(100)] for j in range(12)}
    return json.dumps({"stamp_ns": seq * 10**7, "seq": seq, "columns": cols}).encode()


@pytest.mark.slow  # a load test: seconds of traffic at 10x the nominal rates
def test_zero_loss_at_ten_times_nominal_rates(
    tmp_path: Path, common_config: CommonConfig, zenoh_session_factory, wait_until
) -> None:
    """1 s of traffic at 10× the nominal rates, paced in 5 ms ticks, through Zenoh on
    loopback into a recorder in this process: every message archived, byte-identical."""
    rig, ep = common_config.rig, f"tcp/127.0.0.1:{common_config.port}"
    rec_session = zenoh_session_factory(CommonConfig(rig=rig, listen=[ep]))
    pub_session = zenoh_session_factory(CommonConfig(rig=rig, connect=[ep]))
    sent = {
        t: [
            _raw_payload(seq)
            if t in ("teleop/raw", "sim/truth")
            else json.dumps({"stamp_ns": seq, "seq": seq, "x": 0.1}).encode()
            for seq in range(10 * rate)
        ]
        for t, rate in NOMINAL.items()
    }
    rec = Recorder(Config(common=common_config, out=str(tmp_path / "out")), rec_session)
    rec.start()
    try:
        pubs = {t: declare_publisher(pub_session, key(rig, t)) for t in NOMINAL}
        wait_until(lambda: all(p.matching_status.matching for p in pubs.values()), timeout=10)
        tick = threading.Event()
        ticks = 200  # 5 ms each: 1 s of wall time
        for k in range(ticks):
            for t, rate in NOMINAL.items():
                lo, hi = k * rate * 10 // ticks, (k + 1) * rate * 10 // ticks
                for data in sent[t][lo:hi]:
                    pubs[t].put(data)
            tick.wait(0.005)  # pacing the source, not synchronisation
        total = sum(len(v) for v in sent.values())
        assert rec.wait_flushed(total, timeout=30), rec.health()
    finally:
        rec.stop()
    h = rec.health()
    assert (h["drops"], h["seq_gaps"], h["write_errors"]) == (0, 0, 0)
    got: dict[str, list[bytes]] = {t: [] for t in NOMINAL}
    for m in iter_messages([tmp_path / "out"]):
        got[m.topic.split("/", 2)[2]].append(m.data)
    assert {t: len(v) for t, v in got.items()} == {t: 10 * r for t, r in NOMINAL.items()}
    assert got == sent


# ---------------------------------------------------------------------------- the process

_RECORDER = r"""
import sys
from propid.services.config import CommonConfig
from propid.services.recorder import Config, main
from propid.services.session import open_session

rig, ep, out = sys.argv[1:4]
common = CommonConfig(rig=rig, listen=[ep])
with open_session(common) as s:
    code = main(Config(common=common, out=out, flush_s=0.2, health_period_s=0.05), s)
sys.exit(code)
"""


def _flushed(collector) -> int:
    return max((h["counts"]["flushed"] for h in collector.json()), default=-1)


@pytest.mark.processes
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL])
def test_recorder_process_sigterm_finishes_sigkill_keeps_flushed(
    sig: int,
    tmp_path: Path,
    common_config: CommonConfig,
    zenoh_session_factory,
    collect,
    wait_until,
) -> None:
    from propid.core.stream.messages import decode_health

    rig, ep = common_config.rig, f"tcp/127.0.0.1:{common_config.port}"
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-c", _RECORDER, rig, ep, str(out)])
    try:
        s = zenoh_session_factory(CommonConfig(rig=rig, connect=[ep]))
        health = collect(s, key(rig, "health/recorder"))
        health.wait(1, timeout=30)  # up and subscribed
        pub = declare_publisher(s, key(rig, "teleop/sample"))
        wait_until(lambda: pub.matching_status.matching, timeout=10)
        for i in range(500):
            pub.put(b'{"stamp_ns": %d, "seq": %d}' % (i, i))
        wait_until(lambda: _flushed(health) >= 500, timeout=30, message="never flushed")
        for i in range(500, 600):  # possibly still in the open chunk when killed
            pub.put(b'{"stamp_ns": %d, "seq": %d}' % (i, i))
        if sig == signal.SIGTERM:
            wait_until(lambda: _flushed(health) >= 600, timeout=30)
        proc.send_signal(sig)
        code = proc.wait(20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    assert all(decode_health(p).process == "recorder" for p in health.payloads())
    validator = jsonschema.Draft202012Validator(load_schema("health"))
    for h in health.json():
        validator.validate(h)
    (path,) = out.glob("*.mcap")
    msgs = list(iter_messages([out]))
    seqs = [json.loads(m.data)["seq"] for m in msgs if m.topic.endswith("teleop/sample")]
    assert any(m.topic.endswith("health/recorder") for m in msgs)  # it records itself too
    if sig == signal.SIGTERM:
        assert code == 0 and is_finished(path) and seqs == list(range(600))
    else:
        assert not is_finished(path) and seqs == list(range(len(seqs))) and len(seqs) >= 500

"""Decimator service over real Zenoh on loopback: equals the offline decimator, survives
malformed payloads (counted, estimates-relevant output unchanged), runs as a process."""

from __future__ import annotations

import json
import signal
import threading
from collections.abc import Callable

import jsonschema
import numpy as np
import pytest
import zenoh

from propid.core.stream.decimate import Decimator
from propid.core.stream.messages import (
    decode_raw_block,
    decode_sample_with_seq,
    encode_raw_block,
    raw_block_to_dict,
)
from propid.core.stream.raw import RAW_FIELDS, RawBlock
from propid.schemas import load_schema
from propid.services import decimator as svc
from propid.services.config import CommonConfig, DecimatorServiceConfig
from propid.services.session import HEALTH, RAW, SAMPLE, declare_publisher, key, wait_matching

N_BLOCKS = 120  # 1.2 s of 10 kHz data → 55 samples


def _blocks(n_blocks: int = N_BLOCKS, t0: int = 0) -> list[RawBlock]:
    rng = np.random.default_rng(5)
    out = []
    for b in range(n_blocks):
        t = (b * 100 + np.arange(100)) * 1e-4
        cols = {k: 0.01 * np.sin(2 * np.pi * (1 + i / 5) * t) for i, k in enumerate(RAW_FIELDS)}
        cols["fy"] = cols["fy"] + rng.normal(scale=1e-3, size=100)
        sw = np.zeros(100, dtype=bool)
        sw[50] = b % 30 == 0
        out.append(RawBlock(t0 + b * 10_000_000, b, cols, sw))
    return out


def _offline(blocks: list[RawBlock]) -> list:
    d = Decimator()
    return [s for b in blocks for s in d.update(b)]


def _bad_payloads(good: RawBlock) -> list[bytes]:
    d = raw_block_to_dict(good)
    nan = json.dumps(d).replace(str(d["columns"]["fx"][3]), "NaN", 1).encode()
    wrong = dict(d, n=7)
    old = encode_raw_block(RawBlock(0, 0, good.columns, good.switch))  # out-of-order stamp
    return [
        b"not json at all",
        b"\xff\xfe\x00",
        json.dumps({"stamp_ns": 1}).encode(),
        json.dumps(wrong).encode(),
        nan,
        b"[" + b"1," * 9_000_000 + b"1]",  # huge (> 16 MiB): refused uncopied, "oversized"
        old,
    ]


@pytest.fixture
def running(zenoh_session_factory, common_config: CommonConfig, wait_alive):
    """The decimator service's main() in a thread of this process, on its own session."""
    config = DecimatorServiceConfig(common=common_config)
    session = zenoh_session_factory()
    stop = threading.Event()
    rc: list[int] = []
    t = threading.Thread(target=lambda: rc.append(svc.main(config, session, stop)))
    t.start()
    try:
        wait_alive(zenoh_session_factory(), common_config.rig, "decimator")
        yield stop, rc, t
    finally:
        stop.set()
        t.join(timeout=20)
        assert not t.is_alive()


def _publish(session: zenoh.Session, rig: str, payloads: list[bytes]) -> None:
    pub = declare_publisher(session, key(rig, RAW))
    try:
        assert wait_matching(pub, 10.0)
        for p in payloads:
            pub.put(p)
    finally:
        pub.undeclare()


def test_service_equals_offline_and_survives_malformed_payloads(
    running, zsession: zenoh.Session, rig: str, collect: Callable, wait_until: Callable
) -> None:
    stop, rc, thread = running
    samples = collect(zsession, key(rig, SAMPLE))
    health = collect(zsession, key(rig, f"{HEALTH}/decimator"))
    blocks = _blocks()
    want = _offline(blocks)
    payloads = [encode_raw_block(b) for b in blocks]
    bad = _bad_payloads(blocks[40])
    mixed = payloads[:40] + bad + payloads[40:]  # bad ones in the middle of the stream
    _publish(zsession, rig, mixed)
    got = samples.wait(len(want), timeout=30)
    decoded = [decode_sample_with_seq(p) for _, p in got]
    assert [s for s, _ in decoded] == want  # bit-identical to the offline decimator
    assert [q for _, q in decoded] == list(range(len(want)))
    schema = jsonschema.Draft202012Validator(load_schema("sample"))
    for _, p in got:
        schema.validate(json.loads(p))
    stop.set()
    thread.join(timeout=20)
    assert rc == [0]
    wait_until(lambda: any(m["status"] == "stopping" for m in health.json()), timeout=10)
    final = health.json()[-1]  # the final "stopping" report
    jsonschema.Draft202012Validator(load_schema("health")).validate(final)
    c = final["counts"]
    assert final["status"] == "stopping"
    assert c["received"] == len(mixed) and c["dropped"] == 0
    assert c["bad_raw_block"] == 5 and c["oversized"] == 1 and c["raw_stale"] == 1
    assert c["published"] == len(want)


def test_decimator_process_runs_and_stops_cleanly(
    start_service, zsession: zenoh.Session, rig: str, collect: Callable, wait_alive
) -> None:
    proc = start_service("decimator", "--decimation", "subsample")  # (the default)
    wait_alive(zsession, rig, "decimator")
    samples = collect(zsession, key(rig, SAMPLE))
    blocks = _blocks(30)
    _publish(zsession, rig, [encode_raw_block(b) for b in blocks])
    got = samples.wait(15, timeout=30)
    first = decode_sample_with_seq(got[0][1])[0]
    assert first.stamp_ns == 0 and first.x == blocks[0].columns["remote_x"][0]
    assert proc.stop(signal.SIGINT) == 0  # Ctrl-C is a clean stop too
    summary = json.loads(proc.output().strip().splitlines()[-1])["decimator"]
    assert summary["published"] == 15 and summary["received"] == 30


def test_controller_to_decimator_processes_match_offline(
    start_service, zsession: zenoh.Session, rig: str, collect: Callable, wait_alive
) -> None:
    """controller process → decimator process → this subscriber: the samples equal the
    offline decimator applied to the raw blocks the controller published."""
    raws = collect(zsession, key(rig, RAW))
    samples = collect(zsession, key(rig, SAMPLE))
    dec = start_service("decimator")
    wait_alive(zsession, rig, "decimator")
    ctl = start_service(
        "controller",
        "--speed",
        "max",
        "--trials",
        "2",
        "--pause",
        "0",
        "--set",
        "controller.max_trial_s=0.5",
        "--wait-for",
        "decimator",
    )
    assert ctl.wait(60) == 0
    blocks = [decode_raw_block(p) for _, p in raws.wait(100, timeout=30)]
    want = _offline(blocks)
    got = samples.wait(len(want), timeout=30)
    assert [decode_sample_with_seq(p)[0] for _, p in got] == want
    # two trials, 1 s apart in source time: the decimator restarted its filter once
    assert dec.stop(signal.SIGTERM) == 0
    summary = json.loads(dec.output().strip().splitlines()[-1])["decimator"]
    assert summary["raw_resets"] == 1 and summary["dropped"] == 0

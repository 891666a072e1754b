"""Controller service: trials back to back on a continuous source clock, schema-valid
output, pacing, clean shutdown as a process."""

from __future__ import annotations

import json
import signal
import threading
from collections.abc import Callable

import jsonschema
import zenoh

from propid.core.stream.messages import decode_raw_block, decode_truth_block
from propid.schemas import load_schema
from propid.services import controller as ctl
from propid.services.config import CommonConfig, ControllerConfig
from propid.services.session import RAW, TRUTH, key


def test_two_short_trials_in_process(
    zenoh_session_factory: Callable[..., zenoh.Session],
    common_config: CommonConfig,
    rig: str,
    collect: Callable,
    wait_until: Callable,
) -> None:
    sub_session = zenoh_session_factory()
    raws = collect(sub_session, key(rig, RAW))
    truths = collect(sub_session, key(rig, TRUTH))
    config = ControllerConfig(
        common=common_config, speed="max", trials=2, pause_s=0.0, max_trial_s=0.2, seed=3
    )
    session = zenoh_session_factory()
    svc = ctl.ControllerService(config, session)
    try:
        # publish only once the subscribers are known
        wait_until(lambda: svc._raw.matching_status.matching, message="no raw subscriber")
        svc.run(threading.Event())
    finally:
        svc.close()
    n = svc.c.blocks
    assert n == 2 * 20 and svc.c.truth_blocks == n and svc.c.publish_errors == 0
    got = raws.wait(n, timeout=30)
    truth = truths.wait(n, timeout=30)
    blocks = [decode_raw_block(p) for _, p in got]
    assert [b.seq for b in blocks] == list(range(n))
    t1 = svc.c.trials
    assert [t.seed for t in t1] == [3, 4] and t1[0].end_stamp_ns == 200_000_000
    # trial 2 starts 1 s (minimum gap) after trial 1, on the 20 ms grid
    assert t1[1].start_stamp_ns == 1_200_000_000
    assert blocks[20].stamp_ns == 1_200_000_000
    for a, b in zip(blocks[:19], blocks[1:20], strict=True):
        assert b.stamp_ns == a.stamp_ns + a.n * a.period_ns
    schema_raw = jsonschema.Draft202012Validator(load_schema("raw_block"))
    schema_truth = jsonschema.Draft202012Validator(load_schema("truth_block"))
    for (_, r), (_, t) in zip(got[:3], truth[:3], strict=True):
        schema_raw.validate(json.loads(r))
        schema_truth.validate(json.loads(t))
    tb = [decode_truth_block(p) for _, p in truth]
    assert [t.stamp_ns for t in tb] == [b.stamp_ns for b in blocks]


def test_controller_process_finishes_and_stops_on_sigterm(
    start_service, zsession: zenoh.Session, rig: str, wait_alive, collect: Callable
) -> None:
    done = start_service(
        "controller", "--speed", "20", "--trials", "1", "--set", "controller.max_trial_s=0.3"
    )
    assert done.wait(60) == 0
    summary = json.loads(done.output().strip().splitlines()[-1])["controller"]
    assert summary["blocks"] == 30 and summary["trials"][0]["end_stamp_ns"] == 300_000_000
    raws = collect(zsession, key(rig, RAW))
    forever = start_service("controller", "--speed", "1", "--trials", "0", name="forever")
    wait_alive(zsession, rig, "controller")
    raws.wait(1, timeout=30)  # it is inside a trial
    assert forever.stop(signal.SIGTERM, timeout=15) == 0
    summary = json.loads(forever.output().strip().splitlines()[-1])["controller"]
    assert summary["trials"] and summary["trials"][-1]["completed"] is False


def test_per_step_pacing_paces_every_step_and_reports_lateness(
    zenoh_session_factory: Callable[..., zenoh.Session],
    common_config: CommonConfig,
    rig: str,
    collect: Callable,
    wait_until: Callable,
) -> None:
    sub_session = zenoh_session_factory()
    raws = collect(sub_session, key(rig, RAW))
    config = ControllerConfig(
        common=common_config, speed=1.0, pacing="step", trials=1, max_trial_s=0.1, truth=False
    )
    svc = ctl.ControllerService(config, zenoh_session_factory())
    try:
        wait_until(lambda: svc._raw.matching_status.matching, message="no raw subscriber")
        svc.run(threading.Event())
        snap = svc.snapshot()  # pacing stats since the trial's start: one entry per step
    finally:
        svc.close()
    assert svc.per_step and svc.pacer.period_ns == 100_000
    assert svc.c.blocks == 10 and len(raws.wait(10, timeout=30)) == 10
    assert {"lateness_us_p50", "lateness_us_p99", "lateness_us_max"} <= set(snap.timing)
    assert snap.counts["paced"] == 1000  # every step waited for its deadline, not every block
    assert "overruns" in snap.counts and "paced_rate_hz" in snap.timing

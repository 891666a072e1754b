"""``propid demo`` end to end (real processes on loopback, its own port), run once for the
module; its archive through ``propid identify`` and ``propid replay`` into a fresh segmenter;
SIGKILL of a recorder mid-trial."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from dataclasses import replace
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from propid.core.model.properties import LENGTH_KEYS, PROPERTY_KEYS
from propid.core.stream import messages as codec
from propid.schemas import load_schema
from propid.services.archive import is_finished, iter_messages
from propid.services.identify_cmd import run_identify
from propid.services.recorder import schema_name_for
from propid.services.runtime import Worker
from propid.services.segmenter import Config as SegConfig
from propid.services.segmenter import SegmenterService
from propid.services.session import key

pytestmark = [pytest.mark.slow, pytest.mark.processes]


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("demo") / "archive"
    env = {k: v for k, v in os.environ.items() if not k.startswith("PROPID_")}
    proc = subprocess.run(
        [sys.executable, "-m", "propid.services.cli", "demo", "--json", "--out", str(out)],
        env=env,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=600,
    )
    return {"rc": proc.returncode, "stdout": proc.stdout, "stderr": proc.stderr, "out": out}


@pytest.fixture(scope="module")
def result(demo: dict[str, Any]) -> dict[str, Any]:
    assert demo["rc"] == 0, demo["stderr"][-3000:]
    lines = [ln for ln in demo["stdout"].splitlines() if ln.strip()]
    assert len(lines) == 1, demo["stdout"]  # exactly one JSON object
    return json.loads(lines[0])


def _close(a: dict[str, Any], b: dict[str, Any], tol: float = 1e-9) -> None:
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k]["n"] == b[k]["n"], k
        assert abs(a[k]["value"] - b[k]["value"]) <= tol, (k, a[k], b[k])
        assert abs(a[k]["std"] - b[k]["std"]) <= tol, (k, a[k], b[k])


def test_demo_output_contract(result: dict[str, Any], demo: dict[str, Any]) -> None:
    assert set(result) >= {"estimates", "truth", "archive"}
    assert Path(result["archive"]) == demo["out"]
    assert result["files"] and all(is_finished(Path(f)) for f in result["files"])
    assert sorted(result["truth"]) == sorted(PROPERTY_KEYS)
    for v in result["estimates"].values():
        assert set(v) >= {"value", "std"}
    procs = result["processes"]
    assert procs["decimator"]["dropped"] == 0 and procs["segmenter"]["dropped"] == 0
    assert procs["recorder"]["drops"] == 0
    assert procs["segmenter"]["samples"] == procs["decimator"]["published"] == result["samples"]


def test_demo_estimates_within_1_mm_of_truth(result: dict[str, Any]) -> None:
    est, truth = result["estimates"], result["truth"]
    errors = {
        k: (est[k]["value"] - truth[k]) * (1e3 if k in LENGTH_KEYS else 1.0) if k in est else None
        for k in PROPERTY_KEYS
    }
    bad = {
        k: e for k, e in errors.items() if e is None or abs(e) > (1.0 if k in LENGTH_KEYS else 0.01)
    }
    assert not bad, f"errors (mm; slope as is) beyond 1 mm / 0.01: {bad}"


def test_archive_messages_match_their_schemas(result: dict[str, Any]) -> None:
    validators: dict[str, Any] = {}
    counts: dict[str, int] = {}
    for m in iter_messages(result["files"]):
        name = schema_name_for(m.topic)
        assert name, m.topic
        if name not in validators:
            schema = load_schema(name)
            validators[name] = jsonschema.validators.validator_for(schema)(schema)
        counts[name] = counts.get(name, 0) + 1
        if name in ("raw_block", "truth_block") and counts[name] % 50:
            continue  # a sample of the big blocks is enough
        validators[name].validate(json.loads(m.data))
    assert counts["sample"] == result["samples"] == counts["segmenter_state"]
    assert counts["estimates_message"] >= 1 and counts["event"] >= 1
    assert counts["raw_block"] == result["processes"]["controller"]["blocks"]


def test_identify_of_the_archive_equals_the_live_run(result: dict[str, Any]) -> None:
    offline = run_identify([result["archive"]])
    _close(offline["estimates"], result["estimates"])
    _close(offline["chained"], result["chained"])
    assert all(v["source"] == "refined" for v in result["estimates"].values())
    # the rig's arm compliance came from the archive's metadata, as the live run used it
    assert offline["compliance"] == result["compliance"]
    assert offline["truth"] == result["truth"]
    assert offline["n_samples"] == result["samples"] and offline["n_trials"] == 1


def test_replay_into_a_fresh_segmenter_gives_them_again(
    result: dict[str, Any], common_config, zsession, start_service, wait_until
) -> None:
    comp = result["compliance"]  # the rig's calibration, as the live segmenter had it
    common = replace(
        common_config, arm_compliance=comp["m_per_n"], arm_angular_compliance=comp["rad_per_nm"]
    )
    svc = SegmenterService(SegConfig(common=common), zsession)
    stop = threading.Event()
    worker = Worker("seg", svc.run, stop)
    worker.start()
    try:
        rep = start_service(
            "replay",
            result["archive"],
            "--speed",
            "max",
            "--to-rig",
            common_config.rig,
            "--include",
            "teleop/sample",
            "--set",
            "replay.wait_match_s=20",
            name="replay",
        )
        assert rep.wait(120) == 0, rep.output()
        wait_until(lambda: svc.samples >= result["samples"], timeout=60, message="not replayed")
    finally:
        stop.set()
        worker.join(10)  # the worker refines once more after its last sample
        svc.close()
    assert svc.samples == result["samples"] and svc.trial == 0
    reply = json.loads(svc.estimates_reply())
    assert reply["refining"] is False and reply["samples"] == result["samples"]
    _close(reply["estimates"], result["estimates"])
    _close(svc.segmenter.estimates().to_dict(), result["chained"])


def test_sigkill_of_the_recorder_mid_trial_keeps_what_was_flushed(
    common_config, zsession, start_service, wait_alive, collect, wait_until, tmp_path
) -> None:
    rig = common_config.rig
    health = collect(zsession, key(rig, "health/recorder"))
    rec = start_service(
        "record", "--out", str(tmp_path / "a"), "--set", "recorder.health_period_s=0.1"
    )
    wait_alive(zsession, rig, "recorder")
    ctl = start_service(
        "controller", "--trials", "1", "--speed", "4", "--wait-for", "recorder", name="ctl"
    )

    def flushed() -> int:
        msgs = health.json()
        return int(msgs[-1]["counts"]["flushed"]) if msgs else 0

    wait_until(lambda: flushed() >= 400, timeout=60, message="recorder flushed nothing")
    acknowledged = flushed()
    os.kill(rec.pid, signal.SIGKILL)
    rec.wait(10)
    assert ctl.poll() is None, "the trial ended before the kill: not mid-trial"
    ctl.stop()
    (path,) = (tmp_path / "a").glob("*.mcap")
    assert not is_finished(path)
    seqs: dict[str, list[int]] = {}
    n = 0
    for m in iter_messages([path]):
        name = schema_name_for(m.topic)
        if name in ("raw_block", "truth_block"):
            codec.decode(name, m.data)  # nothing corrupt
        seqs.setdefault(m.topic, []).append(json.loads(m.data)["seq"])
        n += 1
    assert n >= acknowledged
    for topic in (key(rig, "teleop/raw"), key(rig, "sim/truth")):
        assert seqs[topic] == list(range(len(seqs[topic])))  # a gap-free prefix

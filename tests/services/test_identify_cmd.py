"""``propid identify``: archives → per-trial estimates equal to the core's identify."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

from propid.core.ident.identify import identify
from propid.core.ident.refine import final_estimates
from propid.core.ident.refiner import identify_refined
from propid.core.sim.trial import TrialConfig, run_trial
from propid.core.stream.decimate import Decimator
from propid.core.stream.messages import encode_raw_block, encode_sample, encode_truth_block
from propid.services import cli
from propid.services.identify_cmd import run_identify
from propid.services.recorder import ArchiveWriter

RIG = "rigA"


@pytest.fixture(scope="module")
def trial() -> dict[str, Any]:
    dec = Decimator()
    raws, truths, samples = [], [], []
    for raw, truth in run_trial(TrialConfig(seed=0)):
        raws.append(raw)
        truths.append(truth)
        samples.extend(dec.update(raw))
    return {"raw": raws, "truth": truths, "samples": samples}


def _write(path: Path, messages: list[tuple[str, bytes, int]]) -> Path:
    with ArchiveWriter(path, RIG, start_ns=0) as w:
        for topic, data, t in messages:
            w.write(f"propid/{RIG}/{topic}", data, t)
    return path


@pytest.fixture(scope="module")
def one_trial_archive(trial: dict[str, Any], tmp_path_factory) -> Path:
    msgs: list[tuple[str, bytes, int]] = []
    for raw, truth in zip(trial["raw"], trial["truth"], strict=True):
        msgs.append(("teleop/raw", encode_raw_block(raw), raw.stamp_ns))
        msgs.append(("sim/truth", encode_truth_block(truth), raw.stamp_ns))
    for i, s in enumerate(trial["samples"]):
        msgs.append(("teleop/sample", encode_sample(s, i), s.stamp_ns + 1))
    msgs.sort(key=lambda m: m[2])
    return _write(tmp_path_factory.mktemp("one"), msgs)


def _shifted(samples: list[Any], k: int) -> list[Any]:
    span = samples[-1].stamp_ns - samples[0].stamp_ns
    return [replace(s, stamp_ns=s.stamp_ns + k * (span + 1_000_000_000)) for s in samples]


def _same(a: dict[str, Any], b: dict[str, Any]) -> None:
    assert sorted(a) == sorted(b)
    for k in a:
        assert a[k]["n"] == b[k]["n"]
        assert abs(a[k]["value"] - b[k]["value"]) <= 1e-9
        assert abs(a[k]["std"] - b[k]["std"]) <= 1e-9


def _run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    rc = cli.main(["identify", *args])
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_json_output_contract_and_sources(
    trial: dict[str, Any], one_trial_archive: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    chained, refined = identify_refined(trial["samples"])
    expected = final_estimates(chained.estimates, refined)
    assert chained.estimates == identify(trial["samples"]).estimates
    rc, out, _ = _run(capsys, str(one_trial_archive), "--json", "--progress", "off")
    assert rc == 0
    d = json.loads(out)  # exactly one JSON object
    assert d["estimates"] == expected
    assert d["chained"] == chained.estimates
    assert d["refined"] == refined.to_dict()
    # none in the archive: the refinement identifies it (main's refine merge)
    assert d["compliance"] == {"m_per_n": None, "rad_per_nm": None}
    assert d["truth"] == trial["truth"][0].geometry.as_properties()
    assert d["n_samples"] == len(trial["samples"]) and d["n_trials"] == 1
    assert len(d["trials"]) == 1 and d["trials"][0]["estimates"] == expected
    t = d["trials"][0]
    assert t["truth"] == d["truth"]
    # every subtask run with its located start/end and the sample its entry was decided at
    names = [iv["name"] for iv in t["intervals"]]
    assert names[:2] == ["carry", "slide"] and t["events"]
    assert t["intervals"][0]["decided_ns"] is None  # the trial starts in carry
    for iv in t["intervals"][1:]:
        assert iv["start_ns"] <= iv["decided_ns"]
        (enter,) = [
            e for e in t["events"] if e["kind"] == "enter" and e["stamp_ns"] == iv["start_ns"]
        ]
        assert (enter["subtask"], enter["detected_ns"]) == (iv["subtask"], iv["decided_ns"])
    assert t["end_ns"] == max(iv["end_ns"] for iv in t["intervals"] if iv["end_ns"])
    rc, out, _ = _run(capsys, str(one_trial_archive), "--json", "--source", "raw")
    assert rc == 0
    _same(json.loads(out)["estimates"], expected)


def test_several_trials_give_per_trial_results(
    trial: dict[str, Any], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    trials = [_shifted(trial["samples"], k) for k in range(2)]
    msgs = [
        ("teleop/sample", encode_sample(s, i), s.stamp_ns)
        for i, s in enumerate(s for t in trials for s in t)
    ]
    path = _write(tmp_path, msgs)
    rc, out, err = _run(capsys, str(path), "--json", "--progress", "on")
    assert rc == 0
    d = json.loads(out)
    assert d["n_trials"] == 2 and len(d["trials"]) == 2
    for t, samples in zip(d["trials"], trials, strict=True):
        chained, refined = identify_refined(samples)
        assert t["estimates"] == final_estimates(chained.estimates, refined)
        assert t["chained"] == identify(samples).estimates
        assert t["start_ns"] == samples[0].stamp_ns and t["n_samples"] == len(samples)
    assert d["estimates"] == d["trials"][-1]["estimates"]
    assert "truth" not in d  # none recorded
    assert "identify [" in err and "100%" in err  # the progress bar
    direct = run_identify([path])
    assert direct["trials"] == d["trials"]


def test_table_and_errors(
    one_trial_archive: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc, out, _ = _run(capsys, str(one_trial_archive))
    assert rc == 0
    assert "peg_width" in out and "truth" in out and "mm" in out
    rc, _, err = _run(capsys)
    assert rc == 2 and "at least one" in err
    rc, _, err = _run(capsys, str(tmp_path / "nothing.mcap"))
    assert rc == 2 and "error" in err


def test_provisional_transitions_only_when_asked_and_the_same_estimates(
    one_trial_archive: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Offline the fast path is off by default; ``--provisional`` adds its events and
    changes nothing else."""
    fast_kinds = {"provisional", "confirmed", "retracted"}
    runs = {}
    for flag in ((), ("--provisional",)):
        rc, out, _ = _run(capsys, str(one_trial_archive), "--json", "--progress", "off", *flag)
        assert rc == 0
        runs[bool(flag)] = json.loads(out)
    off, on = runs[False], runs[True]
    kinds_off = {e["kind"] for e in off["trials"][0]["events"]}
    kinds_on = {e["kind"] for e in on["trials"][0]["events"]}
    assert not kinds_off & fast_kinds and "provisional" in kinds_on
    assert on["estimates"] == off["estimates"] and on["chained"] == off["chained"]
    assert on["trials"][0]["intervals"] == off["trials"][0]["intervals"]
    confirmed = [e for e in on["trials"][0]["events"] if e["kind"] not in fast_kinds]
    assert confirmed == off["trials"][0]["events"]


def test_a_trial_runs_with_the_compliance_the_live_segmenter_started_it_from() -> None:
    """The live segmenter carries the learned compliance to the next trial and names it in
    its estimates (``rig_prior``); offline, that trial gets the same configs."""
    from propid.core.ident.config import SegmenterConfig
    from propid.core.ident.refine import RefineConfig
    from propid.core.stream.sample import Sample
    from propid.services.identify_cmd import _trial_configs

    chunk = [Sample(t, 0.0, 0.0, 0.0) for t in (1_000, 2_000, 3_000)]
    prior = {"arm_compliance": 2e-4, "arm_compliance_std": 2e-5}
    core, rcfg = SegmenterConfig(), RefineConfig()
    assert _trial_configs(chunk, core, rcfg, [(5_000, prior)]) == (core, rcfg)  # another trial
    c2, r2 = _trial_configs(chunk, core, rcfg, [(500, {}), (2_500, prior)])
    assert c2.arm_stiffness_n_per_m == pytest.approx(1 / 2e-4)
    assert (r2.compliance, r2.compliance_std) == (2e-4, 2e-5)

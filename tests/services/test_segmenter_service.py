"""services/segmenter.py: the segmenter service in-process over a real Zenoh session.

Every message it publishes is validated against its schema; its estimates equal the offline
``identify`` of the same samples; trials reset it; malformed payloads are counted and leave the
estimates unchanged; queryables answer estimates, state and task.
"""

from __future__ import annotations

import json
import math
import threading
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import jsonschema
import pytest

from propid.core.errors import ConfigError
from propid.core.ident.config import SegmenterConfig, TestMode
from propid.core.ident.identify import identify
from propid.core.ident.refine import RefineConfig
from propid.core.model.task import load_task
from propid.core.sim.trial import TrialConfig, run_trial
from propid.core.stream.decimate import Decimator
from propid.core.stream.messages import encode_sample, sample_to_dict
from propid.schemas import load_schema
from propid.services import config as cfgmod
from propid.services.rig import rig_refine_config, rig_segmenter_config
from propid.services.runtime import Worker
from propid.services.segmenter import Config, SegmenterService
from propid.services.session import key, query

SCHEMAS = {
    "ident/state": "segmenter_state",
    "ident/estimates": "estimates_message",
    "ident/events": "event",
}


@pytest.fixture(scope="module")
def samples() -> list[Any]:
    dec = Decimator()
    out: list[Any] = []
    for raw, _truth in run_trial(TrialConfig(seed=0)):
        out.extend(dec.update(raw))
    return out


def assert_same_estimates(a: dict[str, Any], b: dict[str, Any], tol: float = 1e-9) -> None:
    """Equal keys, counts and subtasks; values and stds equal to ``tol`` (the live service
    builds full states, identify takes the fast path: same decisions, rounding may differ)."""
    assert sorted(a) == sorted(b)
    for k in a:
        assert {f: a[k][f] for f in a[k] if f not in ("value", "std")} == {
            f: b[k][f] for f in b[k] if f not in ("value", "std")
        }, k
        assert abs(a[k]["value"] - b[k]["value"]) <= tol, (k, a[k], b[k])
        assert abs(a[k]["std"] - b[k]["std"]) <= tol, (k, a[k], b[k])


def _payloads(samples: list[Any], seq0: int = 0) -> list[bytes]:
    return [encode_sample(s, seq0 + i) for i, s in enumerate(samples)]


def _validator(name: str) -> jsonschema.protocols.Validator:
    schema = load_schema(name)
    cls = jsonschema.validators.validator_for(schema)
    return cls(schema)


def _feed(svc: SegmenterService, payloads: list[bytes]) -> None:
    for p in payloads:
        svc.handle(p)


def test_messages_match_schemas_and_estimates_equal_offline(
    samples: list[Any], common_config, zsession, collect: Callable[..., Any]
) -> None:
    rig = common_config.rig
    got = collect(zsession, key(rig, "ident/**"))
    svc = SegmenterService(Config(common=common_config), zsession)
    try:
        _feed(svc, _payloads(samples))
        total = sum(svc.published.values())
        items = got.wait(total, timeout=30)
        validators = {k: _validator(v) for k, v in SCHEMAS.items()}
        by_topic: dict[str, list[dict[str, Any]]] = {k: [] for k in SCHEMAS}
        for k, payload in items:
            rel = k.split("/", 2)[2]
            msg = json.loads(payload)
            validators[rel].validate(msg)
            by_topic[rel].append(msg)
        assert len(by_topic["ident/state"]) == len(samples)
        assert [m["seq"] for m in by_topic["ident/state"]] == list(range(len(samples)))
        assert [m["stamp_ns"] for m in by_topic["ident/state"]] == [s.stamp_ns for s in samples]
        assert by_topic["ident/events"][0]["kind"] == "trial"
        assert all(m["trial"] == 0 for m in by_topic["ident/estimates"])
        offline = identify(samples)
        assert_same_estimates(by_topic["ident/estimates"][-1]["estimates"], offline.estimates)
        live_events = [m for m in by_topic["ident/events"] if m["kind"] != "trial"]
        assert [{k: v for k, v in m.items() if k not in ("seq", "trial")} for m in live_events] == [
            e.to_dict() for e in offline.events
        ]
        # queryables: the current estimates, state and task
        (_, est), *_ = query(zsession, key(rig, "ident/estimates"))
        assert_same_estimates(json.loads(est)["estimates"], offline.estimates)
        (_, st), *_ = query(zsession, key(rig, "ident/state"))
        assert json.loads(st)["stamp_ns"] == samples[-1].stamp_ns
        assert json.loads(st)["samples"] == len(samples)
        (_, task), *_ = query(zsession, key(rig, "ident/task"))
        assert json.loads(task) == load_task(None).to_dict()
        jsonschema.validate(json.loads(task), load_schema("task"))
        snap = svc.snapshot()
        assert snap.counts["samples"] == len(samples) and snap.counts["trials"] == 1
        assert snap.counts["seq_gaps"] == 0 and snap.counts["rejected"] == 0
    finally:
        svc.close()


def test_each_trial_resets_and_memory_stays_bounded(
    samples: list[Any], common_config, zsession
) -> None:
    svc = SegmenterService(Config(common=common_config), zsession)
    try:
        span = samples[-1].stamp_ns - samples[0].stamp_ns
        one = identify(samples)
        seq = 0
        for k in range(3):  # three trials, each 1 s after the previous one's end
            shift = k * (span + 1_000_000_000)
            trial = [replace(s, stamp_ns=s.stamp_ns + shift) for s in samples]
            _feed(svc, _payloads(trial, seq))
            seq += len(trial)
            assert svc.trial == k
            # from the second trial on, with the arm's compliance the refinement learned
            # (an uncalibrated rig), as the segmenter config of identify shows
            core = rig_segmenter_config(SegmenterConfig(), svc.refine.prior)
            assert (core.arm_stiffness_n_per_m is None) == (k == 0)
            rcfg = rig_refine_config(RefineConfig(), svc.refine.prior)  # anchors with it
            offline = identify(trial, config=core, refine=rcfg).estimates
            assert_same_estimates(svc.segmenter.estimates().to_dict(), offline)
            assert len(svc.segmenter.intervals()) == len(one.intervals)
        assert svc.snapshot().counts["trials"] == 3
        assert svc.snapshot().counts["compliance_learned_trials"] == 2
        assert set(svc.refine.prior) == {
            "arm_compliance", "arm_compliance_std", "arm_angular_compliance",
            "arm_angular_compliance_std",
        }  # fmt: skip
        msg = json.loads(svc.estimates_reply())
        assert msg["rig_prior"] == svc.refine.prior
        # the third trial's live tests: corrected by the compliance learned before it
        assert msg["live_correction"] == svc.segmenter.live_correction != {}
        assert msg["live_correction"]["arm_compliance"] == pytest.approx(
            svc.refine.prior["arm_compliance"], rel=1e-12
        )
        _validator("estimates_message").validate(msg)
        assert svc.snapshot().counts["seq_gaps"] == 0
    finally:
        svc.close()


def _malformed(samples: list[Any]) -> list[bytes]:
    good = sample_to_dict(samples[10], 10)
    nan = json.dumps(good).replace(str(good["fx"]), "NaN", 1).encode()
    assert b"NaN" in nan
    old = dict(good, stamp_ns=samples[0].stamp_ns, seq=11)  # out of order (earlier stamp)
    dup = dict(good, seq=12)  # same stamp again
    return [
        b"\x00not json at all",
        b'{"stamp_ns": 1, "seq": 0}',  # schema-invalid: fields missing
        json.dumps(dict(good, x="left")).encode(),  # schema-invalid: wrong type
        nan,
        b'{"pad": "' + b"x" * (17 * 2**20) + b'"}',  # huge
        b"[1, 2, 3]",
        json.dumps(old).encode(),
        json.dumps(dup).encode(),
    ]


def test_malformed_payloads_are_counted_and_change_nothing(
    samples: list[Any], common_config, zsession
) -> None:
    svc = SegmenterService(Config(common=common_config), zsession)
    try:
        payloads = _payloads(samples)
        bad = _malformed(samples)
        mixed = payloads[:300] + bad + payloads[300:]
        _feed(svc, mixed)
        assert_same_estimates(svc.segmenter.estimates().to_dict(), identify(samples).estimates)
        counts = svc.snapshot().counts
        assert counts["bad_sample"] == 6  # not JSON, 2 schema-invalid, NaN, huge, not an object
        # the two far-earlier stamps were held as candidates of a restarted clock, then
        # discarded as stray when the stream went on (core/stream/trials.py): never fed
        assert (counts["stray_samples"], counts["rejected"]) == (2, 0)
        assert counts["samples"] == len(mixed)
        # seq 11, 12 after 299: a reset (backward jump continued); then 300, 301: a gap
        assert (counts["seq_resets"], counts["seq_backwards"]) == (1, 0)
        assert counts["seq_gaps"] == 300 - 12 - 1
        assert svc.trial == 0
    finally:
        svc.close()


def test_subscription_path_with_worker_thread(
    samples: list[Any], common_config, zenoh_session_factory, wait_until
) -> None:
    """Samples published by another session go through the Inbox and the worker."""
    pub_session = zenoh_session_factory()
    svc_session = zenoh_session_factory()
    svc = SegmenterService(Config(common=common_config), svc_session)
    stop = threading.Event()
    worker = Worker("seg", svc.run, stop)
    worker.start()
    pub = pub_session.declare_publisher(key(common_config.rig, "teleop/sample"))
    try:
        wait_until(lambda: pub.matching_status.matching, timeout=10, message="no subscriber")
        for p in _payloads(samples[:200]):
            pub.put(p)
        pub.put(b"garbage")
        wait_until(lambda: svc.samples == 201, timeout=20, message="not all handled")
    finally:
        stop.set()
        worker.join(10)
        pub.undeclare()
        svc.close()
    assert worker.error is None
    assert svc.snapshot().counts["bad_sample"] == 1
    assert_same_estimates(svc.segmenter.estimates().to_dict(), identify(samples[:200]).estimates)


def test_config_nests_the_core_config_and_names_bad_keys(tmp_path) -> None:
    c = cfgmod.load(
        Config,
        "segmenter",
        env={},
        sets=[
            "segmenter.core.test_mode=chi2",
            "segmenter.core.false_accept_prob=0.001",
            "segmenter.core.commit_lag=none",
            "segmenter.trial_gap_s=0.25",
        ],
    )
    assert c.core.test_mode is TestMode.CHI2
    assert c.core.false_accept_prob == 0.001 and c.core.commit_lag is None
    assert c.gap_ns == 250_000_000
    assert c.core == replace(SegmenterConfig(), test_mode=TestMode.CHI2, false_accept_prob=0.001)
    env = {"PROPID_SEGMENTER_CORE_WINDOW": "40"}
    assert cfgmod.load(Config, "segmenter", env=env).core.window == 40
    with pytest.raises(ConfigError) as e:
        cfgmod.load(Config, "segmenter", env={}, sets=["segmenter.core.test_mode=bogus"])
    assert e.value.key == "segmenter.core.test_mode"
    with pytest.raises(ConfigError) as e:
        cfgmod.load(Config, "segmenter", env={}, sets=["segmenter.trial_gap_s=0"])
    assert "trial_gap_s" in str(e.value)
    with pytest.raises(ConfigError):
        Config(trial_gap_s=math.inf)
    with pytest.raises(ConfigError):
        Config(task_file=str(tmp_path / "missing.toml"))


def test_restart_resumes_the_trial_from_its_checkpoint_with_the_same_estimates(
    samples: list[Any], common_config, zenoh_session_factory, tmp_path
) -> None:
    """Killed after sample 400, restarted: the record is re-fed, the samples published while
    it was down (the decimator's recent ones, here 400..449) are caught up, live ones it already
    has are skipped; the estimates equal an uninterrupted run's to 1e-9, flagged complete."""
    from propid.services.session import RECENT, Answerer

    ckpt = tmp_path / "segmenter.ckpt.npz"
    payloads = _payloads(samples)
    cfg = Config(common=common_config, checkpoint=str(ckpt))
    first = SegmenterService(cfg, zenoh_session_factory())
    try:
        _feed(first, payloads[:400])
        first.save_checkpoint(force=True)
    finally:
        first.close()
    recent = b'{"samples":[' + b",".join(payloads[380:450]) + b"]}"
    decimator = zenoh_session_factory()
    answer = Answerer(decimator, key(common_config.rig, RECENT), lambda: recent)
    second = SegmenterService(cfg, zenoh_session_factory())
    try:
        _feed(second, payloads[440:])  # live again from 440: 440..449 are duplicates
        got = second.segmenter.estimates().to_dict()
        counts = second.snapshot().counts
        msg = json.loads(second.estimates_reply())
    finally:
        second.close()
        answer.stop()
    assert_same_estimates(got, identify(samples).estimates, tol=1e-9)
    assert (counts["caught_up"], counts["caught_up_duplicates"]) == (50, 10)
    assert counts["trials"] == 1 and counts["trial_gaps"] == 0
    assert (msg["complete"], msg["resumed"], msg["gaps"]) == (True, True, 0)


def test_restart_without_catch_up_flags_the_estimates(
    samples: list[Any], common_config, zsession, tmp_path
) -> None:
    ckpt = tmp_path / "segmenter.ckpt.npz"
    payloads = _payloads(samples)
    cfg = Config(common=common_config, checkpoint=str(ckpt))
    first = SegmenterService(cfg, zsession)
    try:
        _feed(first, payloads[:400])
        first.save_checkpoint(force=True)
    finally:
        first.close()
    second = SegmenterService(cfg, zsession)  # nobody answers teleop/recent
    try:
        _feed(second, payloads[500:])  # 100 samples (2 s) lost while it was down
        msg = json.loads(second.estimates_reply())
    finally:
        second.close()
    assert (msg["trial"], msg["resumed"], msg["complete"]) == (0, True, False)
    assert (msg["gaps"], msg["missing_samples"]) == (1, 100)


def test_started_mid_trial_flags_its_estimates(samples: list[Any], common_config, zsession) -> None:
    svc = SegmenterService(Config(common=common_config), zsession)
    try:
        _feed(svc, _payloads(samples[300:], seq0=300))
        msg = json.loads(svc.estimates_reply())
    finally:
        svc.close()
    assert (msg["complete"], msg["resumed"], msg["trial"]) == (False, False, 0)


def test_a_resumed_trial_starts_from_the_compliance_learned_before_the_restart(
    samples: list[Any], common_config, zenoh_session_factory, tmp_path
) -> None:
    """Trial 0 teaches the arm's compliance; killed in trial 1 and restarted, the segmenter
    resumes trial 1 with that learned compliance (its correction and the refinement's
    prior, from the checkpoint), as the uninterrupted one had it."""
    from propid.services.session import RECENT, Answerer

    ckpt = tmp_path / "segmenter.ckpt.npz"
    span = samples[-1].stamp_ns - samples[0].stamp_ns
    second_trial = [replace(s, stamp_ns=s.stamp_ns + span + 1_000_000_000) for s in samples]
    payloads = _payloads(samples + second_trial)
    cut = len(samples) + 400
    cfg = Config(common=common_config, checkpoint=str(ckpt))
    first = SegmenterService(cfg, zenoh_session_factory())
    try:
        _feed(first, payloads[:cut])
        assert first.trial == 1 and first.refine.prior  # learned from trial 0
        learned = (dict(first.refine.prior), first.segmenter.config)
        first.save_checkpoint(force=True)
    finally:
        first.close()
    recent = b'{"samples":[' + b",".join(payloads[cut - 20 : cut]) + b"]}"
    decimator = zenoh_session_factory()
    answer = Answerer(decimator, key(common_config.rig, RECENT), lambda: recent)
    again = SegmenterService(cfg, zenoh_session_factory())
    try:
        _feed(again, payloads[cut:])
        prior, core = dict(again.refine.prior), again.segmenter.config
        assert again.record.resumed and again.trial == 1
    finally:
        again.close()
        answer.stop()
    assert prior == learned[0]
    assert core.arm_stiffness_n_per_m == learned[1].arm_stiffness_n_per_m is not None
    assert core.arm_stiffness_nm_per_rad == learned[1].arm_stiffness_nm_per_rad


def test_a_sample_held_by_the_outlier_check_at_the_end_is_decided_not_lost(
    samples: list[Any], common_config, zsession
) -> None:
    """A stream that stops on a suspect sample in contact (a 2 mm jump the outlier check
    holds for the next one): ``finish`` decides it, as offline ``identify`` does with
    ``Segmenter.flush``, and its row reaches the refinement."""
    cut = 260  # in the slide, 5.2 s
    assert samples[cut - 1].fy < -0.5
    stream = samples[: cut - 1] + [replace(samples[cut - 1], x=samples[cut - 1].x + 2e-3)]
    svc = SegmenterService(Config(common=common_config), zsession)
    try:
        _feed(svc, _payloads(stream))
        assert svc.segmenter.holding  # the case is real: the last sample waits
        rows = len(svc.segmenter.refiner)
        svc.finish()
        assert not svc.segmenter.holding
        assert len(svc.segmenter.refiner) == rows + 1
        offline = identify(stream)
        assert_same_estimates(svc.segmenter.estimates().to_dict(), offline.estimates)
    finally:
        svc.close()

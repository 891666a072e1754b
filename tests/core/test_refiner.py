"""The stepped refinement recorder (core/refiner.py): equals the batch refinement exactly on a
kinematic and a simulated trial, stays bounded, counts what it skips; the final-estimate rule
and RefineResult.to_dict (core/refine.py)."""

from __future__ import annotations

import dataclasses
import json
import math
from types import SimpleNamespace

import numpy as np
import pytest

from propid.core.errors import ConfigError
from propid.core.ident.identify import identify
from propid.core.ident.refine import RefineConfig, RefineResult, final_estimates, refine
from propid.core.ident.refiner import BYTES_PER_SAMPLE, Refiner, identify_refined
from propid.core.ident.segmenter import Segmenter
from propid.core.sim.kinematic import KinematicConfig, kinematic_trial
from propid.core.sim.operator import OperatorConfig
from propid.core.sim.trial import TrialConfig, decimate_simple, run_trial
from propid.core.sim.world import ArmConfig, sim_arm_compliance

SIM = TrialConfig(seed=1, operator=OperatorConfig(slip_probability=0.0))


@pytest.fixture(scope="module")
def sim_samples() -> list:
    return list(decimate_simple(run_trial(SIM)))


@pytest.fixture(scope="module")
def kin_samples() -> list:
    return list(kinematic_trial(KinematicConfig(seed=2)).samples)


def _same(a: RefineResult, b: RefineResult) -> None:
    assert a.ok and b.ok, (a.message, b.message)
    assert a.estimates == b.estimates  # bit for bit
    assert a.counts == b.counts and a.sigma == b.sigma and a.inflation == b.inflation
    assert a.cost == b.cost


def _fed(samples: list, states: list, cfg: RefineConfig | None = None) -> Refiner:
    r = Refiner(config=cfg)
    for s, st in zip(samples, states, strict=True):
        r.update(s, st)
    return r


@pytest.mark.parametrize("which", ["kin_samples", "sim_samples"])
@pytest.mark.parametrize("compliance", [False, True])
def test_result_equals_batch_refine(which: str, compliance: bool, request) -> None:
    samples = request.getfixturevalue(which)
    c = sim_arm_compliance(SIM) if compliance else (0.0, 0.0)
    cfg = RefineConfig(compliance=c[0], angular_compliance=c[1])
    ident = identify(samples, keep_states=True, refine=cfg)  # anchored with the same config
    batch = refine(samples, ident, config=cfg)
    rec = _fed(samples, ident.states, cfg)
    got = rec.result(ident.intervals)
    _same(batch, got)
    assert rec.result(ident.intervals) is got  # unchanged input: the same result
    assert got.n_samples == len(rec) == len(samples) and got.dropped == 0
    assert set(got.estimates) >= {"peg_width", "table_offset", "hole_right_wall"}
    # the one-pass convenience (no kept states) gives the same identification and refinement
    res, ref = identify_refined(samples, refine_config=cfg)
    assert res.estimates == ident.estimates and res.states is None
    assert [i.to_dict() for i in res.intervals] == [i.to_dict() for i in ident.intervals]
    _same(batch, ref)


def test_live_segmenter_states(kin_samples: list) -> None:
    seg = Segmenter()
    rec = Refiner()
    for s in kin_samples:
        rec.update(s, seg.update(s))
    batch = refine(kin_samples, identify(kin_samples, keep_states=True))
    _same(batch, rec.result(seg.intervals()))
    assert rec.nbytes == len(kin_samples) * BYTES_PER_SAMPLE == len(kin_samples) * 68


def test_skipped_and_unreadable_are_counted_not_stored(kin_samples: list) -> None:
    seg = Segmenter()
    rec = Refiner()
    bad = dataclasses.replace(kin_samples[5], x=math.nan)
    stream = [*kin_samples[:10], bad, *kin_samples[10:]]
    for s in stream:
        rec.update(s, seg.update(s))
    assert rec.skipped == 1 and len(rec) == len(kin_samples)
    ok_state = SimpleNamespace(stamp_ns=10**18, subtask=1, attempt=1, accepted=False,
                               skipped=False)  # fmt: skip
    rec.update(object(), ok_state)  # unreadable sample: counted
    rec.update(kin_samples[0], None)  # no state: counted
    assert rec.bad == 2 and len(rec) == len(kin_samples)
    rec.reset()
    assert len(rec) == 0 and rec.skipped == rec.bad == rec.dropped == 0
    res = rec.result([])
    assert not res.ok and res.message == "no samples" and res.estimates == {}


def test_bounded_drops_oldest_and_counts(kin_samples: list) -> None:
    ident = identify(kin_samples, keep_states=True)
    cap = 256
    rec = _fed(kin_samples, ident.states, RefineConfig(max_samples=cap))
    n = len(kin_samples)
    assert len(rec) <= cap and rec.dropped == n - len(rec) and rec.dropped > 0
    held = np.array(rec._st)  # the newest samples, in order
    assert held.tolist() == [s.stamp_ns for s in kin_samples[n - len(rec) :]]
    res = rec.result(ident.intervals)  # still runs on what is held
    assert res.dropped == rec.dropped and res.n_samples == len(rec)
    assert res.ok or res.message


def test_drops_before_the_first_contact_change_nothing(kin_samples: list) -> None:
    ident = identify(kin_samples, keep_states=True)
    stamps = [s.stamp_ns for s in kin_samples]
    first = min(iv.start_ns for iv in ident.intervals if iv.subtask > 1)
    k0 = stamps.index(first)  # the carry (no contact) lasts k0 samples
    cap = len(kin_samples) - k0 // 2  # drops come in cap // 64 chunks: all within the carry
    rec = _fed(kin_samples, ident.states, RefineConfig(max_samples=cap))
    assert 0 < rec.dropped < k0 and len(rec) <= cap
    got = rec.result(ident.intervals)
    _same(refine(kin_samples, ident), got)
    assert got.dropped == rec.dropped


def test_final_estimates_rule() -> None:
    chained = {
        "peg_width": {"value": 0.0125, "std": 1e-4, "n": 90, "subtask": "slide", "attempts": 1},
        "hole_depth": {"value": 0.024, "std": 2e-4, "n": 40, "subtask": "bottom", "attempts": 1},
    }
    ref = RefineResult(
        estimates={
            "peg_width": {"value": 0.0127, "std": 2e-5, "n": 300},
            "hole_depth": {"value": math.nan, "std": 1e-5, "n": 300},  # failed for this key
            "table_offset": {"value": -0.08, "std": 1e-5, "n": 300},
        },
        ok=True,
    )
    out = final_estimates(chained, ref)
    assert list(out) == ["peg_width", "table_offset", "hole_depth"]  # PROPERTY_KEYS order
    assert out["peg_width"] == {"value": 0.0127, "std": 2e-5, "n": 300, "subtask": "slide",
                                "attempts": 1, "source": "refined"}  # fmt: skip
    assert out["hole_depth"] == {**chained["hole_depth"], "source": "chained"}
    assert out["table_offset"]["source"] == "refined"
    failed = dataclasses.replace(ref, ok=False)
    assert final_estimates(chained, failed) == {
        k: {**v, "source": "chained"} for k, v in chained.items()
    }
    assert final_estimates({}, RefineResult()) == {}


def test_to_dict_is_json_ready(kin_samples: list) -> None:
    res, ref = identify_refined(kin_samples)
    d = ref.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["ok"] is True and d["estimates"] == ref.estimates
    assert set(d) == {"estimates", "ok", "message", "counts", "sigma", "inflation", "cost",
                      "n_samples", "dropped", "notes"}  # fmt: skip
    assert all(set(e) == {"value", "std", "n"} for e in d["estimates"].values())
    assert RefineResult().to_dict()["cost"] is None


def test_sim_arm_compliance_reads_the_arm() -> None:
    arm = ArmConfig()
    assert sim_arm_compliance() == (1.0 / arm.stiffness, 1.0 / arm.angular_stiffness)
    stiff = ArmConfig(stiffness=2000.0, angular_stiffness=10.0)
    assert sim_arm_compliance(TrialConfig(arm=stiff)) == (1 / 2000.0, 1 / 10.0)
    assert sim_arm_compliance(stiff) == (1 / 2000.0, 1 / 10.0)
    with pytest.raises(TypeError):
        sim_arm_compliance("arm")


def test_defaults_and_config_checks() -> None:
    cfg = RefineConfig()
    assert cfg.compliance is None and cfg.angular_compliance is None  # unknown: estimated
    assert cfg.max_samples >= 3600 * 50
    for bad in (0, -5, 1.5):
        with pytest.raises(ConfigError):
            RefineConfig(max_samples=bad)
    r = Refiner(window=40)
    assert r.window == 40 and r.guard == 20
    assert Refiner(config=RefineConfig(window=20, boundary_guard=3)).guard == 3


def test_rows_since_a_stamp_are_a_fresh_recorders(kin_samples: list) -> None:
    """``rows(intervals, since_ns)`` (the anchoring's refit of one cycle) equals the rows of
    a recorder fed only the samples from ``since_ns`` on, with the intervals from there;
    ``force_variation(since_ns)`` likewise."""
    seg = Segmenter(details=False)
    states = [seg.update(s) for s in kin_samples]
    intervals = seg.intervals()
    since = intervals[2].start_ns
    later = [iv for iv in intervals if iv.start_ns >= since]
    whole = _fed(kin_samples, states)
    tail = [(s, st) for s, st in zip(kin_samples, states, strict=True) if st.stamp_ns >= since]
    fresh = _fed([s for s, _ in tail], [st for _, st in tail])
    got, want = whole.rows(later, since), fresh.rows(later)
    assert got.keys() == want.keys() and got
    for c in got:
        assert np.array_equal(got[c], want[c]), c
    assert whole.force_variation(since) == fresh.force_variation()
    assert whole.rows(intervals, None).keys() >= got.keys()

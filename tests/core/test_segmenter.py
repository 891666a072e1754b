"""The stepped segmenter: subtask sequence, exact fits, bad input, schemas, retries, modes."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from propid.core.errors import ConfigError, MessageError
from propid.core.ident.config import SegmenterConfig, TestMode
from propid.core.ident.segmenter import Segmenter
from propid.core.model.properties import Geometry
from propid.core.sim.kinematic import PERIOD_NS, KinematicConfig, kinematic_trial
from propid.core.stream.messages import decode_sample
from propid.core.stream.sample import Sample

SCHEMAS = Path(__file__).resolve().parents[2] / "schemas"


def _validator(name: str) -> jsonschema.Draft202012Validator:
    return jsonschema.Draft202012Validator(json.loads((SCHEMAS / name).read_text()))


def _run(samples, config=None):
    seg = Segmenter(None, config)
    states = [seg.update(s) for s in samples]
    return seg, states


def _entries(states) -> list[tuple[int, int, int]]:
    return [(e.subtask, e.stamp_ns, e.detected_ns) for st in states for e in st.events
            if e.kind == "enter"]  # fmt: skip


def _true_starts(trial) -> dict[int, int]:
    out = {}
    for k, lab in enumerate(trial.subtask):
        if k and lab != trial.subtask[k - 1]:
            out.setdefault(int(lab), trial.samples[k].stamp_ns)
    return out


@pytest.mark.parametrize("noise", [False, True])
def test_exact_and_noisy_trial_passes_all_seven_subtasks_in_order(noise: bool) -> None:
    tr = kinematic_trial(KinematicConfig(noise=noise, seed=1))
    seg, states = _run(tr.samples)
    ent = _entries(states)
    assert [e[0] for e in ent] == [2, 3, 4, 5, 6, 7]
    truth = _true_starts(tr)
    for idx, stamp, detected in ent:
        err = (stamp - truth[idx]) * 1e-9
        lag = (detected - truth[idx]) * 1e-9
        print(f"subtask {idx}: boundary error {err:+.2f} s, detected {lag:+.2f} s after truth")
        assert abs(err) <= 0.6  # within one window (30 samples)
        assert -0.1 <= lag <= 1.3
    assert states[-1].subtask == 7
    assert [i.subtask for i in seg.intervals()] == [1, 2, 3, 4, 5, 6, 7]


def test_exact_data_windows_fit_with_r2_one_and_exact_parameters() -> None:
    tr = kinematic_trial(KinematicConfig(noise=False))
    truth = tr.geometry.as_properties()
    seg, states = _run(tr.samples)
    checked = 0
    for st, lab in zip(states, tr.subtask, strict=True):
        if st.subtask != lab or not st.accepted:
            continue
        for h in st.to_dict()["hypotheses"]:
            if h["role"] != "current" or h["kind"] != "fit" or lab != h["subtask"]:
                continue
            assert h["r2"] == pytest.approx(1.0, abs=1e-9)
            for k, v in h["window_estimate"].items():
                assert v == pytest.approx(truth[k], abs=1e-9), k
            checked += 1
    assert checked > 100
    for k, e in seg.estimates().to_dict().items():
        assert e["value"] == pytest.approx(truth[k], abs=1e-9), k


def test_states_events_and_estimates_match_their_schemas() -> None:
    tr = kinematic_trial(KinematicConfig(seed=2, retry=True))
    names = ("segmenter_state.schema.json", "event.schema.json", "estimates.schema.json")
    vs, ve, vest = (_validator(n) for n in names)
    seg = Segmenter()
    n_events = 0
    for s in tr.samples:
        st = seg.update(s)
        d = st.to_dict()
        json.dumps(d, allow_nan=False)
        vs.validate(d)
        for e in st.events:
            ve.validate(e.to_dict())
            n_events += 1
    est = seg.estimates().to_dict()
    vest.validate(est)
    json.dumps(est, allow_nan=False)
    assert n_events > 10


def test_bad_input_is_skipped_counted_and_never_raises() -> None:
    tr = kinematic_trial(KinematicConfig(seed=3))
    clean = _run(tr.samples)[0].estimates().to_dict()
    s0 = tr.samples[500]

    class NoForce:
        stamp_ns = s0.stamp_ns + 1
        x = y = theta = vx = vy = omega = fx = torque = 0.0

    bad = [
        dataclasses.replace(s0, x=math.nan),
        dataclasses.replace(s0, fy=math.inf),
        dataclasses.replace(s0, vx=-math.inf),
        dataclasses.replace(s0),  # repeated stamp
        dataclasses.replace(s0, stamp_ns=s0.stamp_ns - PERIOD_NS),  # earlier stamp
        NoForce(),  # missing field
        dataclasses.replace(s0, theta="0.1"),  # type: ignore[arg-type]
        dataclasses.replace(s0, stamp_ns=float(s0.stamp_ns + 5)),  # type: ignore[arg-type]
        dataclasses.replace(s0, stamp_ns=s0.stamp_ns + 7, x=1e200),
        None,
    ]
    seg = Segmenter()
    seen = []
    for i, s in enumerate(tr.samples):
        seg.update(s)
        if i == 500:
            for b in bad:
                st = seg.update(b)
                assert st.skipped
                seen.append(st.skip_reason)
    st = seg.update(dataclasses.replace(tr.samples[-1], stamp_ns=tr.samples[-1].stamp_ns + 1))
    assert st.bad_total == len(bad)
    assert st.bad_counts == {
        "non-finite field": 3,
        "repeated stamp": 1,
        "earlier stamp": 1,
        "missing field: fy": 1,
        "non-numeric field": 1,
        "stamp_ns not an integer": 1,
        "out-of-range field": 1,
        "missing field: stamp_ns": 1,
    }
    assert st.to_dict()["bad_input"]["last_reason"] == "missing field: stamp_ns"
    assert seg.estimates().to_dict() == clean  # skipped samples change nothing


def test_samples_decoded_at_the_edge_give_the_same_estimates() -> None:
    """Core takes Samples only; a message decoded at the service edge (dict → Sample) gives
    the same estimates, and a mapping missing a field is refused there, naming it."""
    tr = kinematic_trial(KinematicConfig(seed=13))
    a = _run(tr.samples)[0].estimates().to_dict()
    seg = Segmenter()
    for i, s in enumerate(tr.samples):
        seg.update(decode_sample({**dataclasses.asdict(s), "seq": i}))
    assert seg.estimates().to_dict() == a
    with pytest.raises(MessageError, match="missing field.*'y'"):
        decode_sample({"stamp_ns": 1, "seq": 0, "x": 0.0})


def test_retry_returns_to_carry_and_pools_consistent_attempts() -> None:
    tr = kinematic_trial(KinematicConfig(seed=5, retry=True))
    seg, states = _run(tr.samples)
    kinds = [(e.kind, e.subtask) for st in states for e in st.events]
    assert ("retry", 3) in kinds
    ent = [e[0] for e in _entries(states)]
    assert ent == [2, 3, 1, 2, 3, 4, 5, 6, 7]
    assert states[-1].attempt == 2
    est = seg.estimates()
    assert est.properties["peg_width"].attempts == 2  # two consistent slides pooled
    assert est.properties["hole_corner_x"].attempts == 2
    assert est.dropped_attempts == 0
    truth = tr.geometry.as_properties()
    for k, e in est.properties.items():
        assert abs(e.value - truth[k]) < 3 * e.std + 1e-12, k


def test_inconsistent_second_cycle_replaces_the_first() -> None:
    """Two tasks on different tables: estimates are not averaged; the latest wins."""
    a = kinematic_trial(KinematicConfig(seed=6, noise=False))
    g = Geometry(table_offset=-0.085, hole_corner_y=-0.085)
    b = kinematic_trial(
        KinematicConfig(seed=7, noise=False, geometry=g, start_ns=a.samples[-1].stamp_ns + 1)
    )
    seg, states = _run(a.samples + b.samples)
    kinds = [e.kind for st in states for e in st.events]
    assert "cycle" in kinds
    est = seg.estimates()
    assert est.dropped_attempts >= 2  # at least slide (B) and insert_one (β) moved
    for k, e in est.properties.items():
        assert e.value == pytest.approx(g.as_properties()[k], abs=1e-9), k


def test_liftoff_in_slide_is_a_retry_not_a_freeze() -> None:
    tr = kinematic_trial(KinematicConfig(seed=8))
    cut = [i for i, lab in enumerate(tr.subtask) if lab == 2][120]
    # lifted: no force, the peg 10 mm up (clear of the table)
    lifted = [dataclasses.replace(s, fy=0.0, y=s.y + 0.01) for s in tr.samples[cut : cut + 40]]
    samples = tr.samples[:cut] + lifted + tr.samples[cut + 40 :]
    _, states = _run(samples)
    kinds = [(e.kind, e.subtask) for st in states for e in st.events]
    assert ("retry", 2) in kinds
    assert states[-1].subtask == 7


def test_force_drop_without_lifting_is_not_a_retry() -> None:
    """The same 40 samples without force but the peg still on the table (as when the force
    drops while the peg tips into the hole): not a lift-off, no retry; the gate holds the
    windows meanwhile and the segmentation goes on."""
    tr = kinematic_trial(KinematicConfig(seed=8))
    cut = [i for i, lab in enumerate(tr.subtask) if lab == 2][120]
    dropped = [dataclasses.replace(s, fy=0.0) for s in tr.samples[cut : cut + 40]]
    samples = tr.samples[:cut] + dropped + tr.samples[cut + 40 :]
    _, states = _run(samples)
    kinds = [e.kind for st in states for e in st.events]
    assert "retry" not in kinds
    assert all(st.attempt == 1 for st in states)
    assert states[-1].subtask == 7


def _window_counts(samples, config) -> tuple[int, int]:
    """(accepted, tested) full windows of the slide hypothesis over ``samples``."""
    seg = Segmenter(None, config)
    acc = tested = 0
    for s in samples:
        st = seg.update(s)
        for row in st.tests:
            if row.role == "current" and row.kind == "fit" and row.fit is not None:
                tested += 1
                acc += row.accepted
    return acc, tested


def _slope_stream(ripple: float) -> list[Sample]:
    """A pushed corner sliding 80 mm along a table of slope 0.5, rocking, with a ripple of
    ``ripple`` metres (period 0.2 s) off the line: large motion in τ, small misfit."""
    g = Geometry()
    m = 0.5
    out = []
    for i in range(200):
        t = i * 0.02
        th = 0.45 + 0.15 * math.sin(2 * math.pi * 0.8 * t)
        cx = -0.06 + 0.02 * t
        cy = m * cx + g.table_offset + ripple * math.sin(2 * math.pi * t / 0.2)
        c, s = math.cos(th), math.sin(th)
        x = cx + 0.5 * g.peg_width * c - g.peg_length * s
        y = cy + 0.5 * g.peg_width * s + g.peg_length * c
        out.append(Sample(i * PERIOD_NS, x, y, th, fy=-1.0))
    return out


def _flat_stream() -> list[Sample]:
    """Straight motion at a constant angle, pushed: fits a line with R² = 1."""
    return [Sample(i * PERIOD_NS, -0.05 + 2e-4 * i, -0.02 + 1e-4 * i, 0.45, fy=-1.0)
            for i in range(200)]  # fmt: skip


def test_r2_rewards_large_motion_chi2_does_not() -> None:
    """Same data, both tests. A corner rippling 0.15 mm off the line during an 80 mm slide on a
    sloped table: R² ≥ 0.99 accepts (the motion makes SS_tot large), the χ² test against a
    0.05 mm noise level rejects. Straight motion at a constant angle fits with R² = 1 but the
    excitation check rejects it in both modes."""
    r2cfg = SegmenterConfig()
    chicfg = SegmenterConfig(test_mode=TestMode.CHI2, noise_std=5e-5)
    rows = {}
    for name, data in (
        ("rippled", _slope_stream(0.00015)),
        ("on the line", _slope_stream(0.0)),
        ("constant angle", _flat_stream()),
    ):
        rows[name] = (_window_counts(data, r2cfg), _window_counts(data, chicfg))
        print(f"{name:15s} R2 accepted {rows[name][0][0]}/{rows[name][0][1]}   "
              f"chi2 accepted {rows[name][1][0]}/{rows[name][1][1]}")  # fmt: skip
    (r2_off, n_off), (chi_off, _) = rows["rippled"]
    assert r2_off > 0.5 * n_off and chi_off == 0
    assert rows["on the line"][0][0] == rows["on the line"][0][1] == rows["on the line"][1][0]
    assert rows["constant angle"][0][0] == 0 and rows["constant angle"][1][0] == 0


def test_both_modes_segment_the_same_trials() -> None:
    """Compare R² and χ² on the same data: boundary errors per subtask (printed)."""
    for seed in (0, 1):
        tr = kinematic_trial(KinematicConfig(seed=seed))
        truth = _true_starts(tr)
        for mode in (TestMode.R2, TestMode.CHI2):
            _, states = _run(tr.samples, SegmenterConfig(test_mode=mode))
            ent = _entries(states)
            assert [e[0] for e in ent] == [2, 3, 4, 5, 6, 7], (seed, mode)
            errs = [round((s - truth[i]) * 1e-9, 2) for i, s, _ in ent]
            print(f"seed {seed} {mode.value:4s} boundary errors (s): {errs}")


def test_reset_restarts() -> None:
    tr = kinematic_trial(KinematicConfig(seed=9))
    seg = Segmenter()
    for s in tr.samples:
        seg.update(s)
    first = seg.estimates().to_dict()
    seg.reset()
    assert seg.estimates().to_dict() == {}
    for s in tr.samples:
        seg.update(s)
    assert seg.estimates().to_dict() == first


def test_estimates_changed_flag() -> None:
    tr = kinematic_trial(KinematicConfig(seed=10))
    _, states = _run(tr.samples)
    flags = np.array([st.estimates_changed for st in states])
    assert 0 < flags.sum() < len(flags)


def test_arm_compliance_compensation_recovers_the_tip() -> None:
    """Exact data seen through a compliant arm (encoders on the motor side: measured =
    true + F/k, F the controller output, as core/sim/world.py): with the arm's stiffness in
    config the estimates are exact again; without, biased."""
    k, kt = 5000.0, 20.0
    tr = kinematic_trial(KinematicConfig(noise=False))
    truth = tr.geometry.as_properties()
    bent = []
    for i, s in enumerate(tr.samples):
        tq = -0.02 * math.sin(0.05 * i) if s.fy < -0.2 else 0.0
        bent.append(
            dataclasses.replace(
                s, x=s.x + s.fx / k, y=s.y + s.fy / k, theta=s.theta + tq / kt, torque=tq
            )
        )
    comp = SegmenterConfig(arm_stiffness_n_per_m=k, arm_stiffness_nm_per_rad=kt)
    seg, _ = _run(bent, comp)
    est = seg.estimates().to_dict()
    assert set(est) == set(truth)
    for key, e in est.items():
        assert e["value"] == pytest.approx(truth[key], abs=1e-9), key
    raw = _run(bent)[0].estimates().to_dict()
    worst = max(abs(raw[key]["value"] - truth[key]) for key in raw if key != "table_slope")
    assert worst > 1e-4
    for bad in (0.0, -1.0, math.inf, True):
        with pytest.raises(ConfigError):
            SegmenterConfig(arm_stiffness_n_per_m=bad)
        with pytest.raises(ConfigError):
            SegmenterConfig(arm_stiffness_nm_per_rad=bad)


def _test_state(t) -> tuple:
    fit = t.fit
    wls = None
    if t.wls is not None:
        wls = (list(t.wls._rows), t.wls._head, list(t.wls._state), t.wls._since, t.wls.rejected)
    exc = None if t.exc is None else (list(t.exc.g), list(t.exc.rows), t.exc.head, t.exc.count)
    ring = (list(t.ring), t.head, t.n) if t.res is not None else None
    fitv = None if fit is None else (fit.theta, fit.r2, fit.sigma, fit.ss_res, fit.ss_tot)
    return (t.ok, repr(t.ss), repr(t.cond), fitv, wls, exc, ring)


@pytest.mark.parametrize("length", [1, 7, 30, 45])
def test_replay_equals_feeding_each_sample(length: int) -> None:
    """ContactTest.replay (the buffered window fed to a fresh test) leaves the same state
    and answer as update() on each sample, for every kind of test."""
    from propid.core.ident.hypothesis import ContactTest
    from propid.core.model.properties import Contact

    g = Geometry()
    known = {**g.as_properties(), "hole_right_wall": 0.0}
    cfg = SegmenterConfig()
    rng = np.random.default_rng(length)
    pts = []
    for i in range(length):
        th = 0.3 + 0.05 * math.sin(i / 4) + 1e-4 * rng.normal()
        x, y = 0.01 * math.cos(i / 7), -0.02 + 1e-3 * i
        pts.append((x, y, math.cos(th), math.sin(th), th, i))
    for contact in Contact:
        for fitted in (True, False):
            if fitted and contact is Contact.PEG_SIDE_ON_RIGHT_WALL:
                continue
            a = ContactTest(contact, fitted, known, cfg, lambda: 1.0)
            b = ContactTest(contact, fitted, known, cfg, lambda: 1.0)
            ok_b = False
            for p in pts:
                ok_b = b.update(*p[:5])
            assert a.replay(pts) == ok_b
            assert _test_state(a) == _test_state(b)


def test_spread_sums_brought_up_to_date_lazily_are_the_per_sample_sums() -> None:
    """The spread read every sample and read only now and then (gaps up to several windows:
    the sums catch up from the kept samples) give the same bits."""
    from propid.core.ident.history import SampleHistory

    tr = kinematic_trial(KinematicConfig(seed=2))
    cfg = SegmenterConfig()
    every, sparse = (SampleHistory(cfg.window, 4 * cfg.window, cfg.spread_lever) for _ in "ab")
    for k, smp in enumerate(tr.samples[:700]):
        th = smp.theta
        pose = (smp.x, smp.y, math.cos(th), math.sin(th), th, smp.stamp_ns)
        every.push(pose, smp.fy)
        sparse.push(pose, smp.fy)
        v = every.spread2()
        if k % 37 == 0 or k % 101 == 0 or k < 3:
            assert sparse.spread2() == v


@pytest.mark.parametrize("seed", [0, 3])
def test_a_short_hold_after_a_short_seat_is_complete_not_release(seed: int) -> None:
    """A 1 s complete after a 1.2 s seat (the hold issue 9's evaluation describes): the
    seat's windows pass up to a window into the still phase, so complete is tested on a
    window overlapping them by ``known_overlap`` (its contacts are all known); located
    within 2 samples of the truth. Without the overlap it is missed (seat → release)."""
    from propid.core.ident.identify import identify

    tr = kinematic_trial(KinematicConfig(seed=seed, seat_s=1.2, complete_s=1.0))
    r = identify(tr.samples)
    assert [iv.subtask for iv in r.intervals] == [1, 2, 3, 4, 5, 6, 7]
    ((start, _end),) = r.interval_of(6)
    assert abs(start - tr.intervals()[6][0][0]) <= 2 * 20_000_000
    off = identify(tr.samples, config=SegmenterConfig(known_overlap=0))
    assert [iv.subtask for iv in off.intervals] == [1, 2, 3, 4, 5, 7]  # the case is real


@pytest.mark.parametrize("seed", [3, 8])
def test_a_fast_operator_reaches_every_subtask(seed: int) -> None:
    """Insertions and seat of 1.2 s each on an uncalibrated arm with a varying push: the
    2-contact insertion's windows stop passing before it has ``min_accepted`` committed
    samples (the lag alone is 1.2 s), and the seat used to be tested never (the segmenter
    stayed in the insertion: [1, 2, 3, 4] on both seeds). A current subtask that stops
    passing with the force on commits what it accepted at once and the next is built from
    that; seat and complete are located within 5 samples of the truth."""
    from propid.core.ident.identify import identify

    tr = kinematic_trial(
        KinematicConfig(
            seed=seed,
            compliance=2e-4,
            angular_compliance=0.05,
            push_variation=0.35,
            push_hz=0.5,
            friction=0.2,
            pos_noise=2e-5,
            rock_amplitude=math.radians(5.0),
            slide_s=2.5,
            insert_one_s=1.2,
            insert_two_s=1.2,
            seat_s=1.2,
            complete_s=1.0,
        )  # fmt: skip
    )
    r = identify(tr.samples)
    assert [iv.subtask for iv in r.intervals] == [1, 2, 3, 4, 5, 6, 7]
    truth = tr.intervals()
    for sub in (5, 6):
        ((start, _end),) = r.interval_of(sub)
        assert abs(start - truth[sub][0][0]) <= 5 * PERIOD_NS

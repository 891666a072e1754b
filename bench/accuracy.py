"""Accuracy study (issue 5): N simulated trials, identified through the live code path.

    python bench/accuracy.py --trials 50 --seed 0 [--workers 2] [--window 30] [--alpha-r 0.99]
        [--decimation filter|subsample] [--compliance auto|0|M_PER_N] [--no-chi2]
        [--summary final|chained|refined|refined+comp] [--seg KEY=VALUE ...]

Each trial: ``SimulatedTrial(TrialConfig(seed=S+i, randomise=True))`` (geometry and operator
drawn from their ranges, printed) → the streaming ``Decimator`` (default mode, what the live
decimator service runs) → the live segmenter (``Segmenter.update``) with the stepped joint
refinement recorders (``core.refiner.Refiner``, what ``identify_refined`` runs) →
``core.scoring`` against the truth. Variants per test mode (R², and χ² = ``TestMode.CHI2``):
``chained`` (the segmenter's own estimates), ``refined`` (joint refinement, no compliance
compensation), ``refined+comp`` (with ``--compliance auto`` = the simulated arm's 1/k and
1/k_θ, ``core.sim.world.sim_arm_compliance``: it stands for a calibrated rig's constants) and
``final`` (``core.refine.final_estimates``: refined+comp where the refinement succeeded for
the key, else chained — what the live system publishes).

Prints per property the median / 95th-percentile absolute error (mm; slope ×1), the ±2 std
coverage and the identified share, per boundary the median delay of the automatic
segmentation (its located boundary, core/boundary.py), of its decision (when the live state
switched) and of the switch against the true transition, the paper's Table 1 errors beside, and the
elapsed time. Coverage is over the trials that identified the property. The last three lines
summarise the live system's final estimates (R² test; ``--summary`` picks another variant),
after the same three figures of the chained estimates alone:
``worst_median_error_mm`` (largest median |error| over the length properties),
``worst_calibration`` (smallest ±2 std coverage) and ``identified_share`` (trials with
every property identified).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from dataclasses import fields, replace
from multiprocessing import Pool
from typing import Any

import numpy as np

from propid.core.eval import scoring
from propid.core.eval.compliance import data_compliance
from propid.core.ident.config import SegmenterConfig, TestMode
from propid.core.ident.refine import RefineConfig, final_estimates
from propid.core.ident.refiner import Refiner
from propid.core.ident.segmenter import Segmenter
from propid.core.model.properties import LENGTH_KEYS, PROPERTY_KEYS
from propid.core.sim.kinematic import KinematicConfig, kinematic_trial
from propid.core.sim.operator import OperatorConfig
from propid.core.sim.trial import (
    RANDOM_RANGES,
    WIDE_RANGES,
    TrialConfig,
    run_trial,
    wide_geometry,
)
from propid.core.sim.world import sim_arm_compliance
from propid.core.stream.decimate import Decimator, DecimatorConfig
from propid.services.rig import rig_refine_config, rig_segmenter_config

#: The paper's Table 1 |estimate − direct measurement| (mm; slope dimensionless).
PAPER_ERRORS_MM: dict[str, float] = scoring.paper_errors()

TARGET_MEDIAN_MM = 0.3
TARGET_P95_MM = 1.0
TARGET_SLOPE = 0.003
TARGET_COVERAGE = 0.90
TARGET_IDENTIFIED = 0.95
TARGET_DELAY_MS = 60.0


def _scale(key: str) -> float:
    """SI → report units: mm for lengths, 1 for the slope."""
    return 1.0 if key == "table_slope" else 1e3


def _score(est: dict[str, Any], truth: dict[str, float]) -> dict[str, Any]:
    return {
        "err": scoring.property_errors(est, truth),
        "cov": scoring.covered(est, truth),
        "all": scoring.all_identified(est),
    }


def run_one(args: tuple[int, dict[str, Any]]) -> dict[str, Any]:
    """One trial, every variant; returns plain data for the parent."""
    seed, opt = args
    t0 = time.perf_counter()
    tcfg = TrialConfig(seed=seed, randomise=True)
    dec = Decimator(DecimatorConfig(mode=opt["decimation"]))
    samples = []
    lab_parts, sw_parts, st_parts = [], [], []
    geometry = None
    for raw, truth in run_trial(tcfg):
        samples.extend(dec.update(raw))
        st_parts.append(raw.stamps_ns())
        lab_parts.append(truth.subtask)
        sw_parts.append(raw.switch)
        geometry = truth.geometry
    assert geometry is not None
    stamps = np.concatenate(st_parts)
    truth_runs = scoring.label_runs(stamps, np.concatenate(lab_parts))
    presses = scoring.switch_presses(stamps, np.concatenate(sw_parts))
    true_props = geometry.as_properties()
    end_ns = int(stamps[-1])
    seg = replace(SegmenterConfig(window=opt["window"], alpha_r=opt["alpha_r"]), **opt["seg"])
    comp = opt["compliance"]
    out: dict[str, Any] = {"seed": seed, "n_samples": len(samples)}
    for mode in opt["modes"]:
        cfg = replace(seg, test_mode=TestMode(mode))
        # the live path: Segmenter.update + Refiner.update per sample (identify_refined)
        sg = Segmenter(None, cfg, details=False)
        events = []
        rc = RefineConfig(window=cfg.window, boundary_guard=cfg.boundary_guard)
        recs = {"refined": Refiner(sg.task, rc)}
        if comp is not None:
            rcc = replace(rc, compliance=comp[0], angular_compliance=comp[1])
            recs["refined+comp"] = Refiner(sg.task, rcc)
        for smp in samples:
            st = sg.update(smp)
            if st.events:
                events.extend(st.events)
            for rec in recs.values():
                rec.update(smp, st)
        intervals = sg.intervals()
        chained = sg.estimates().to_dict()
        auto = scoring.interval_runs(intervals, end_ns)
        delays = scoring.boundary_delays(truth_runs, auto, presses)
        out[f"{mode}/chained"] = _score(chained, true_props)
        refined = {}
        for name, rec in recs.items():
            refined[name] = rec.result(intervals, sg.refine_start)
            out[f"{mode}/{name}"] = _score(refined[name].estimates, true_props)
        live = refined["refined+comp" if comp is not None else "refined"]
        if comp is not None:
            # the live system with a calibrated rig (services/rig.py): the segmenter also
            # corrects each sample by the arm's compliance, and the refinement compensates it
            rig = {"arm_compliance": comp[0], "arm_angular_compliance": comp[1]}
            lcfg = rig_segmenter_config(cfg, rig)
            sg = Segmenter(None, lcfg, details=False, refine=rig_refine_config(rc, rig))
            assert sg.refiner is not None  # the segmenter records for its refinement
            rec = sg.refiner
            events = []
            for smp in samples:
                st = sg.update(smp)
                if st.events:
                    events.extend(st.events)
            intervals = sg.intervals()
            chained = sg.estimates().to_dict()
            live = rec.result(intervals, sg.refine_start)
            auto = scoring.interval_runs(intervals, end_ns)
            delays = scoring.boundary_delays(truth_runs, auto, presses)
            out[f"{mode}/chained+comp"] = _score(chained, true_props)
        out[f"{mode}/final"] = _score(final_estimates(chained, live), true_props)
        # the decision's latency: when the segmenter's state switched (the enter event's
        # detected_ns), against the located boundary it reports
        decided = {(e.subtask, e.stamp_ns): e.detected_ns for e in events if e.kind == "enter"}
        out[f"{mode}/delays"] = [
            (d.from_subtask, d.to_subtask, d.auto_delay_ns, d.switch_delay_ns,
             None if d.auto_ns is None or (d.to_subtask, d.auto_ns) not in decided
             else decided[(d.to_subtask, d.auto_ns)] - d.truth_ns)
            for d in delays
        ]  # fmt: skip
        out[f"{mode}/overlap"] = scoring.overlap_share(truth_runs, auto)
        # the live state with the fast path: provisional transitions, then confirmed
        changes = scoring.live_changes(events)
        out[f"{mode}/fast"] = scoring.decided_delays(truth_runs, changes)
        out[f"{mode}/provisional"] = sum(e.kind == "provisional" for e in events)
        out[f"{mode}/retracted"] = sum(e.kind == "retracted" for e in events)
    out["switch_overlap"] = scoring.overlap_share(
        truth_runs, scoring.switch_runs(presses, truth_runs)
    )
    if opt.get("uncalibrated", True):
        out.update(_uncalibrated(seed, opt))
    out["seconds"] = time.perf_counter() - t0
    return out


#: The uncalibrated rig (issue 9): compliance drawn per trial (m/N), angular in proportion
#: (the simulated arm's ratio, rad/(N·m) per m/N), push varying, friction on the slide.
UNCAL_COMPLIANCE = (0.0, 0.3e-3)
UNCAL_ANGULAR_RATIO = 250.0
UNCAL_PUSH_VARIATION = (0.2, 0.5)
UNCAL_PUSH_FREQUENCY_HZ = (0.2, 0.8)
UNCAL_FRICTION = (0.1, 0.4)


def uncalibrated_config(
    seed: int, wide: bool = False, contact_stiffness: float | None = None
) -> tuple[TrialConfig, float, float, float]:
    """(trial, compliance m/N, angular rad/(N·m), μ) of the uncalibrated variant's trial;
    ``wide``: its geometry from core/sim/trial.py ``wide_geometry`` (w 8–20 mm, L 40–70 mm,
    hole width 1.6–2.4 w, depth 0.3–0.8 L); ``contact_stiffness``: the penalty contact's
    (N/m; None: core/sim/contact.py's default)."""
    rng = np.random.default_rng([seed, 9])
    c = max(float(rng.uniform(*UNCAL_COMPLIANCE)), 1e-7)
    ct = c * UNCAL_ANGULAR_RATIO
    mu = float(rng.uniform(*UNCAL_FRICTION))
    base = TrialConfig()
    geometry = wide_geometry(np.random.default_rng([seed, 77])) if wide else None
    tcfg = TrialConfig(
        seed=seed,
        geometry=geometry,
        randomise=not wide,
        arm=replace(base.arm, stiffness=1.0 / c, angular_stiffness=1.0 / ct),
        contact=replace(base.contact, friction=mu,
                        stiffness=contact_stiffness or base.contact.stiffness),
        operator=replace(base.operator, push_variation=UNCAL_PUSH_VARIATION,
                         push_frequency_hz=UNCAL_PUSH_FREQUENCY_HZ),
    )  # fmt: skip
    return tcfg, c, ct, mu


def kinematic_rig_config(seed: int) -> tuple[KinematicConfig, float, float, float]:
    """(trial, compliance m/N, angular rad/(N·m), μ) of the kinematic uncalibrated rig: 50 Hz
    trials drawn as issue 9's independent evaluation describes its own (core/sim/kinematic.py:
    each subtask's constraints exact, the pose displaced along the force estimate by the
    arm's compliance): wide geometry, tilt 25–40°, rocking 3–8°, a push varying 20–50 % at
    0.2–0.8 Hz, μ 0.1–0.3 on the slide, 10–30 µm position noise, 30 µm and 0.02–0.08°
    counts, 0.3 % outliers, 0–0.3 mm/N; the insertion complete held still for 1 s, as that
    evaluation describes its trials' (the kinematic default is 1.5 s)."""
    rng = np.random.default_rng([seed, 31])
    c = max(float(rng.uniform(*UNCAL_COMPLIANCE)), 1e-7)
    mu = float(rng.uniform(0.1, 0.3))
    kcfg = KinematicConfig(
        geometry=wide_geometry(rng), seed=seed, contact_force=float(rng.uniform(1.5, 3.0)),
        slide_tilt=math.radians(rng.uniform(25.0, 40.0)),
        rock_amplitude=math.radians(rng.uniform(3.0, 8.0)),
        push_variation=float(rng.uniform(*UNCAL_PUSH_VARIATION)),
        push_hz=float(rng.uniform(*UNCAL_PUSH_FREQUENCY_HZ)), friction=mu, compliance=c,
        angular_compliance=c * UNCAL_ANGULAR_RATIO, pos_noise=float(rng.uniform(1e-5, 3e-5)),
        angle_quant=math.radians(rng.uniform(0.02, 0.08)), outliers=0.003, complete_s=1.0,
    )  # fmt: skip
    return kcfg, c, c * UNCAL_ANGULAR_RATIO, mu


def _uncalibrated(seed: int, opt: dict[str, Any]) -> dict[str, Any]:
    """The uncalibrated variant (R² test): no compliance given to propid, which estimates
    it (default RefineConfig: unknown with its PHANToM-class prior); on the dynamic
    simulator, or the kinematic rig (``opt["kinematic"]``)."""
    if opt.get("kinematic"):
        kcfg, c, ct, mu = kinematic_rig_config(seed)
        samples = kinematic_trial(kcfg).samples
        geometry = kcfg.geometry
        data_c = (c, ct)  # the pose is displaced by the arm's compliance alone
    else:
        tcfg, c, ct, mu = uncalibrated_config(
            seed, opt.get("wide", False), opt.get("contact_stiffness")
        )
        dec = Decimator(DecimatorConfig(mode=opt["decimation"]))
        samples = []
        labels: dict[int, int] = {}
        for raw, truth in run_trial(tcfg):
            samples.extend(dec.update(raw))
            geometry = truth.geometry
            for i in range(truth.n):
                labels[truth.stamp_ns + i * truth.period_ns] = int(truth.contacts[i])
        # the penalty contacts' own give is in the poses too (core/eval/compliance.py)
        data_c = _data_compliance(samples, labels, geometry, (c, ct))
    cfg = replace(SegmenterConfig(window=opt["window"], alpha_r=opt["alpha_r"]), **opt["seg"])
    rc = RefineConfig(window=cfg.window, boundary_guard=cfg.boundary_guard)
    sg = Segmenter(None, cfg, details=False, refine=rc)
    assert sg.refiner is not None  # the segmenter records for its refinement
    rec = sg.refiner
    names = []
    for smp in samples:
        st = sg.update(smp)
        if st.events:
            names.extend(e.subtask for e in st.events if e.kind == "enter")
    res = rec.result(sg.intervals(), sg.refine_start)
    final = final_estimates(sg.estimates().to_dict(), res)
    out = {"uncal/final": _score(final, geometry.as_properties())}
    e = res.estimates if res.ok else {}
    out["uncal/compliance"] = {
        "truth": (c, ct, mu),
        "data": data_c,
        "est": tuple(e.get(k, {}).get("value") for k in
                     ("arm_compliance", "arm_angular_compliance", "table_friction")),
        "std": tuple(e.get(k, {}).get("std") for k in
                     ("arm_compliance", "arm_angular_compliance", "table_friction")),
    }  # fmt: skip
    out["uncal/entered"] = sorted(set(names))
    return out


def _uncal_summary(results: list[dict[str, Any]]) -> dict[str, float]:
    """Print the compliance and friction errors; return the compliance's median relative
    error."""
    print("\n== uncalibrated: arm compliance, angular compliance, table friction ==")
    print(f"{'property':<24} {'median rel err':>14} {'p95 rel err':>11} {'cov±2σ':>7} {'ident':>6}")
    out = {}
    for j, k in enumerate(("arm_compliance", "arm_angular_compliance", "table_friction")):
        rel, cov, n = [], [], 0
        for r in results:
            d = r["uncal/compliance"]
            t, v, sd = d["truth"][j], d["est"][j], d["std"][j]
            if v is None or t <= 0:
                continue
            n += 1
            rel.append(abs(v - t) / t)
            cov.append(abs(v - t) <= 2 * sd)
        med, p95 = scoring.median_p95(rel)
        print(f"{k:<24} {_fmt(med):>14} {_fmt(p95):>11} {_fmt(scoring.share(cov), 2):>7} "
              f"{_fmt(n / len(results), 2):>6}")  # fmt: skip
        out[k] = med
    _data_lines(results)
    entered = [r["uncal/entered"] for r in results]
    shares = [f"{s}: {sum(s in e for e in entered) / len(entered):.2f}" for s in range(2, 8)]
    print("subtask entered in share of trials: " + ", ".join(shares))
    return out


def _data_compliance(
    samples: list[Any], labels: dict[int, int], geometry: Any, start: tuple[float, float]
) -> tuple[float, float] | None:
    """The (c, c_θ) the trial's poses contain (core/eval/compliance.py), over the samples
    whose step the truth labels."""
    rows, masks = [], []
    for s in samples:
        m = labels.get(s.stamp_ns)
        if m is not None:
            rows.append((s.x, s.y, math.cos(s.theta), math.sin(s.theta), s.theta,
                         s.fx, s.fy, s.torque, s.stamp_ns * 1e-9))  # fmt: skip
            masks.append(m)
    if not rows:
        return None
    return data_compliance(np.array(rows), np.array(masks), geometry.as_properties(), start)


def _data_lines(results: list[dict[str, Any]]) -> None:
    """Print the compliances' errors against what the poses contain (core/eval/compliance.py:
    the arm's deflection and the simulated contacts' give), where that differs from the
    arm's own (the dynamic simulator, not the kinematic rig)."""
    comp = [r["uncal/compliance"] for r in results]
    if all(d.get("data") == d["truth"][:2] for d in comp):
        return
    for j, k in enumerate(("c", "c_θ")):
        rel, cov = [], []
        for d in comp:
            t, v, sd = (d.get("data") or (math.nan, math.nan))[j], d["est"][j], d["std"][j]
            if v is not None and t > 0:
                rel.append(abs(v - t) / t)
                cov.append(abs(v - t) <= 2 * sd)
        med, p95 = scoring.median_p95(rel)
        print(f"{'  ' + k + ' vs data':<24} {_fmt(med):>14} {_fmt(p95):>11} "
              f"{_fmt(scoring.share(cov), 2):>7}")  # fmt: skip
    print(
        "  (vs data: c = arm_compliance and c_θ = arm_angular_compliance against the compliance "
        "the simulated poses contain, the arm's deflection and the penalty contacts' give, "
        "fitted with the true geometry and contact labels; core/eval/compliance.py)"
    )


def _fmt(v: float, nd: int = 3) -> str:
    return "  n/a" if not math.isfinite(v) else f"{v:.{nd}f}"


def _variant_table(results: list[dict[str, Any]], variant: str) -> dict[str, Any]:
    """Print one variant's per-property table; return its summary numbers."""
    print(f"\n== {variant}: per property (mm; table_slope dimensionless) ==")
    print(f"{'property':<16} {'median':>8} {'p95':>8} {'cov±2σ':>7} {'ident':>6} {'paper':>6}")
    worst_med, worst_cov, worst_p95, slope_med = 0.0, 1.0, 0.0, math.nan
    for k in PROPERTY_KEYS:
        errs = [r[variant]["err"][k] for r in results]
        vals = [e * _scale(k) for e in errs if e is not None]
        med, p95 = scoring.median_p95(vals)
        # calibration over the trials that identified the property (no std otherwise)
        cov = scoring.share(
            r[variant]["cov"][k] for r in results if r[variant]["cov"][k] is not None
        )
        ident = sum(e is not None for e in errs) / len(errs)
        paper = PAPER_ERRORS_MM.get(k)
        print(
            f"{k:<16} {_fmt(med):>8} {_fmt(p95):>8} {_fmt(cov, 2):>7} {_fmt(ident, 2):>6} "
            f"{'' if paper is None else f'{paper:.2f}':>6}"
        )
        if k in LENGTH_KEYS:
            worst_med = max(worst_med, med if math.isfinite(med) else math.inf)
            worst_p95 = max(worst_p95, p95 if math.isfinite(p95) else math.inf)
        else:
            slope_med = med
        worst_cov = min(worst_cov, cov)
    share_all = scoring.share(r[variant]["all"] for r in results)
    print(
        f"worst length median {_fmt(worst_med)} mm (target ≤ {TARGET_MEDIAN_MM}), worst p95 "
        f"{_fmt(worst_p95)} mm (≤ {TARGET_P95_MM}), slope median {_fmt(slope_med, 4)} "
        f"(≤ {TARGET_SLOPE}), worst coverage {_fmt(worst_cov, 2)} (≥ {TARGET_COVERAGE}), "
        f"all identified {_fmt(share_all, 2)} (≥ {TARGET_IDENTIFIED})"
    )
    return {"med": worst_med, "cov": worst_cov, "share": share_all, "p95": worst_p95}


def _delay_table(results: list[dict[str, Any]], mode: str) -> None:
    print(f"\n== boundary delays, {mode} test (ms, found − true; median, p95 of |·|) ==")
    print(
        "auto: the segmenter's located boundary (its intervals and events); decided: when its "
        "state switched (events' detected_ns, the live latency); switch: the operator's press"
    )
    print(f"{'boundary':<10} {'n':>4} {'auto med':>9} {'auto |p95|':>10} {'missed':>6} "
          f"{'decided med':>11} {'switch med':>10}")  # fmt: skip
    rows: dict[tuple[int, int], list[tuple[Any, ...]]] = {}
    for r in results:
        for a, b, *d in r[f"{mode}/delays"]:
            rows.setdefault((a, b), []).append(tuple(d))
    for (a, b), v in sorted(rows.items()):
        da = [x[0] / 1e6 for x in v if x[0] is not None]
        ds = [x[1] / 1e6 for x in v if x[1] is not None]
        dd = [x[2] / 1e6 for x in v if x[2] is not None]
        missed = sum(x[0] is None for x in v)
        med_a = float(np.median(da)) if da else math.nan
        p95_a = float(np.percentile(np.abs(da), 95)) if da else math.nan
        med_d = float(np.median(dd)) if dd else math.nan
        med_s = float(np.median(ds)) if ds else math.nan
        print(f"{a}→{b:<7} {len(v):>4} {_fmt(med_a, 0):>9} {_fmt(p95_a, 0):>10} {missed:>6} "
              f"{_fmt(med_d, 0):>11} {_fmt(med_s, 0):>10}")  # fmt: skip
    ov = [r[f"{mode}/overlap"] for r in results]
    print(f"time share labelled as truth: automatic {np.nanmedian(ov):.3f} (median over trials), "
          f"switch {np.nanmedian([r['switch_overlap'] for r in results]):.3f}")  # fmt: skip


def _fast_table(results: list[dict[str, Any]], mode: str) -> dict[str, float]:
    """Per boundary: when the live state switched (provisional, else confirmed) against the
    true transition, the confirmed decision and the switch; the summary figures."""
    print(f"\n== live decisions, fast path, {mode} test (ms after the true transition) ==")
    print("decided: the state's subtask first shows the new one (a provisional transition, "
          "or the confirmed one); confirmed: the full test's decision")  # fmt: skip
    print(f"{'boundary':<10} {'n':>4} {'decided med':>11} {'decided |p95|':>13} "
          f"{'confirmed med':>13} {'missed':>6} {'switch med':>10}")  # fmt: skip
    rows: dict[tuple[int, int], list[Any]] = {}
    conf: dict[tuple[int, int], list[float]] = {}
    for r in results:
        for a, b, d in r[f"{mode}/fast"]:
            rows.setdefault((a, b), []).append(d)
        for a, b, _auto, sw, dec in r[f"{mode}/delays"]:
            conf.setdefault((a, b), []).append(dec)
            conf.setdefault((a, b, "sw"), []).append(sw)  # type: ignore[arg-type]
    worst_med = worst_p95 = 0.0
    n_all = n_missed = 0
    for (a, b), v in sorted(rows.items()):
        dd = [x / 1e6 for x in v if x is not None]
        missed = sum(x is None for x in v)
        n_all += len(v)
        n_missed += missed
        med = float(np.median(dd)) if dd else math.nan
        p95 = float(np.percentile(np.abs(dd), 95)) if dd else math.nan
        cm = [x / 1e6 for x in conf.get((a, b), []) if x is not None]
        sw = [x / 1e6 for x in conf.get((a, b, "sw"), []) if x is not None]  # type: ignore[call-overload]
        print(f"{a}→{b:<7} {len(v):>4} {_fmt(med, 0):>11} {_fmt(p95, 0):>13} "
              f"{_fmt(float(np.median(cm)) if cm else math.nan, 0):>13} {missed:>6} "
              f"{_fmt(float(np.median(sw)) if sw else math.nan, 0):>10}")  # fmt: skip
        worst_med = max(worst_med, med if math.isfinite(med) else math.inf)
        worst_p95 = max(worst_p95, p95 if math.isfinite(p95) else math.inf)
    prov = sum(r[f"{mode}/provisional"] for r in results)
    retr = sum(r[f"{mode}/retracted"] for r in results)
    print(f"provisional transitions: {prov}, retracted: {retr}")
    return {
        "worst_decided_median_ms": worst_med,
        "worst_decided_p95_ms": worst_p95,
        "missed_boundary_share": n_missed / n_all if n_all else math.nan,
        "retracted_share": retr / prov if prov else 0.0,
    }


def _soak(minutes: float = 10.0) -> float:
    """False provisional transitions per hour of steady contact: 10 minutes of a rocked slide
    along the table and 10 minutes flush in the hole (complete), each without a change
    (kinematic trials cut before the next subtask; PHANToM-class noise)."""
    from propid.core.sim.kinematic import KinematicConfig, kinematic_trial

    seconds = minutes * 60.0
    false, hours = 0, 0.0
    for label, cfg in (
        (2, KinematicConfig(seed=11, slide_s=seconds)),
        (6, KinematicConfig(seed=12, complete_s=seconds)),
    ):
        tr = kinematic_trial(cfg)
        last = max(i for i, lab in enumerate(tr.subtask) if lab == label) - 100
        seg = Segmenter(None, SegmenterConfig(), details=False)
        first = None
        for k, smp in enumerate(tr.samples[:last]):
            for e in seg.step(smp):
                if e.kind == "enter" and e.subtask == label and first is None:
                    first = k
                elif e.kind == "provisional" and first is not None:
                    false += 1
        if first is not None:
            hours += (last - first) * 0.02 / 3600.0
    print(f"\nsteady-contact soak: {hours * 60:.1f} min in slide and complete, "
          f"{false} provisional transitions")  # fmt: skip
    return false / hours if hours else math.nan


def _seg_overrides(items: list[str]) -> dict[str, Any]:
    """``KEY=VALUE`` → SegmenterConfig overrides, converted to the field's default's type."""
    base = SegmenterConfig()
    out: dict[str, Any] = {}
    for item in items:
        key, _, text = item.partition("=")
        if not hasattr(base, key):
            raise SystemExit(f"--seg: unknown SegmenterConfig key {key!r}")
        default = getattr(base, key)
        kind = type(default) if default is not None else float
        if kind is bool:  # bool("false") is True
            if text.lower() not in ("true", "false"):
                raise SystemExit(f"--seg {key}: expected true or false, got {text!r}")
            out[key] = text.lower() == "true"
        else:
            out[key] = None if text == "None" else kind(text)
    SegmenterConfig(**out)  # check
    return out


def _parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=50)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--window", type=int, default=SegmenterConfig.window)
    p.add_argument("--alpha-r", type=float, default=SegmenterConfig.alpha_r)
    p.add_argument(
        "--decimation",
        choices=["filter", "subsample"],
        default=DecimatorConfig().mode,
        help="decimator mode (default: the Decimator's default)",
    )
    p.add_argument("--compliance", default="auto", help="auto | 0 (off) | m/N")
    p.add_argument(
        "--summary",
        choices=["final", "chained", "refined", "refined+comp"],
        default="final",
        help="which estimates the last three lines summarise (R² test)",
    )
    p.add_argument(
        "--seg",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="another SegmenterConfig value, e.g. force_cutoff_hz=10 (repeatable)",
    )
    p.add_argument("--no-chi2", action="store_true", help="skip the χ² comparison")
    p.add_argument(
        "--no-uncalibrated", action="store_true", help="skip the uncalibrated-rig variant"
    )
    p.add_argument(
        "--wide-geometry",
        action="store_true",
        help="the uncalibrated variant's geometry from the wide ranges (w 8-20 mm, L 40-70 "
        "mm, hole width 1.6-2.4 w, depth 0.3-0.8 L; core/sim/trial.py WIDE_RANGES)",
    )
    p.add_argument(
        "--contact-stiffness",
        type=float,
        default=None,
        metavar="N_PER_M",
        help="the uncalibrated variant's simulated penalty contact stiffness (default: "
        "core/sim/contact.py's 2e5 N/m, whose 5 um/N the pose sees in series with the "
        "arm's compliance)",
    )
    p.add_argument(
        "--kinematic-rig",
        action="store_true",
        help="the uncalibrated variant on kinematic trials drawn as issue 9's evaluation "
        "describes its own (kinematic_rig_config: the pose displaced along the force "
        "estimate, wide geometry, 0.3 %% outliers)",
    )
    a = p.parse_args(argv)
    if a.contact_stiffness is not None and not a.contact_stiffness > 0:
        p.error(f"--contact-stiffness: expected a stiffness > 0 (N/m), got {a.contact_stiffness}")
    return a


def main(argv: list[str] | None = None) -> int:
    a = _parse(argv)
    arm = sim_arm_compliance(TrialConfig())
    if a.compliance == "auto":
        comp: tuple[float, float] | None = arm
    elif float(a.compliance) == 0.0:
        comp = None
    else:
        comp = (float(a.compliance), arm[1])
    modes = ["r2"] if a.no_chi2 else ["r2", "chi2"]
    seg_over = _seg_overrides(a.seg)
    opt = {"window": a.window, "alpha_r": a.alpha_r, "decimation": a.decimation,
           "compliance": comp, "modes": modes, "seg": seg_over,
           "uncalibrated": not a.no_uncalibrated, "wide": a.wide_geometry,
           "kinematic": a.kinematic_rig, "contact_stiffness": a.contact_stiffness}  # fmt: skip
    print(f"accuracy study: {a.trials} trials, seeds {a.seed}..{a.seed + a.trials - 1}, "
          f"{a.workers} workers, window {a.window}, alpha_r {a.alpha_r}, decimator "
          f"{a.decimation}, refine compliance {comp}, segmenter overrides {seg_over}")  # fmt: skip
    print("geometry ranges (± around the reference rig, mm; slope ×1): " + ", ".join(
        f"{k} ±{v * _scale(k):g}" for k, v in RANDOM_RANGES.items()))  # fmt: skip
    if a.wide_geometry or a.kinematic_rig:
        print("uncalibrated variant's geometry (core/sim/trial.py WIDE_RANGES, SI): " + ", ".join(
            f"{k} {lo:g}..{hi:g}" for k, (lo, hi) in WIDE_RANGES.items()))  # fmt: skip
    op = OperatorConfig()
    print("operator ranges: " + ", ".join(
        f"{f.name} {getattr(op, f.name)}" for f in fields(op)))  # fmt: skip
    t0 = time.perf_counter()
    jobs = [(a.seed + i, opt) for i in range(a.trials)]
    if a.workers > 1:
        with Pool(min(a.workers, os.cpu_count() or 1)) as pool:
            results = pool.map(run_one, jobs, chunksize=1)
    else:
        results = [run_one(j) for j in jobs]
    elapsed = time.perf_counter() - t0
    variants = [
        k
        for k in results[0]
        if k.count("/") == 1
        and not k.endswith(
            ("delays", "overlap", "compliance", "entered", "fast", "provisional", "retracted")
        )
    ]
    summ = {v: _variant_table(results, v) for v in variants}
    for mode in modes:
        _delay_table(results, mode)
    fast = _fast_table(results, "r2")
    soak = _soak()
    print(
        "\n== variants side by side (worst length median mm / worst coverage / all identified) =="
    )
    for v, s in summ.items():
        print(f"{v:<18} {_fmt(s['med'])} / {_fmt(s['cov'], 2)} / {_fmt(s['share'], 2)}")
    print(f"elapsed_s: {elapsed:.1f} ({elapsed / len(results):.2f} s/trial wall, "
          f"{np.mean([r['seconds'] for r in results]):.2f} s/trial cpu)")  # fmt: skip
    ch = summ["r2/chained"]
    print(f"chained estimates alone (r2/chained): worst_median_error_mm {ch['med']:.3f}, "
          f"worst_calibration {ch['cov']:.2f}, identified_share {ch['share']:.2f}")  # fmt: skip
    live = summ[f"r2/{a.summary}"]
    if a.summary == "final":
        src = ("refined+comp over the compensated segmenter (services/rig.py)" if comp is not None
               else "refined (no compliance compensation)")  # fmt: skip
        what = (f"the live system's final estimates: {src} where the refinement succeeded for "
                "the key, else chained")  # fmt: skip
        if comp is not None and a.compliance == "auto":
            what += (f"; compliance auto = the simulated arm's own {comp[0]:.3g} m/N, "
                     f"{comp[1]:.3g} rad/(N·m), standing for a calibrated rig")  # fmt: skip
    else:
        what = "the chained estimates alone" if a.summary == "chained" else "offline variant"
    print(f"summary of r2/{a.summary} ({what}):")
    print(f"worst_median_error_mm: {live['med']:.3f}")
    print(f"worst_calibration: {live['cov']:.2f}")
    print(f"identified_share: {live['share']:.2f}")
    print("live decisions with the fast path (R² test; the state's subtask switches):")
    for key in ("worst_decided_median_ms", "worst_decided_p95_ms"):
        print(f"{key}: {fast[key]:.0f}")
    for key in ("missed_boundary_share", "retracted_share"):
        print(f"{key}: {fast[key]:.3f}")
    print(f"false_provisional_per_hour: {soak:.1f}")
    if not a.no_uncalibrated:
        un = _uncal_summary(results)
        uf = summ["uncal/final"]
        if a.kinematic_rig:
            print(
                "summary of uncal/final (the kinematic uncalibrated rig, kinematic_rig_config: "
                "compliance 0-0.3 mm/N along the force estimate not given, push varying "
                "20-50 % at 0.2-0.8 Hz, friction 0.1-0.3, geometry from WIDE_RANGES):"
            )
        else:
            print(
                "summary of uncal/final (uncalibrated rig: compliance 0-0.3 mm/N per trial not "
                "given, push varying 20-50 % at 0.2-0.8 Hz, friction 0.1-0.4"
                + (", geometry from WIDE_RANGES):" if a.wide_geometry else "):")
            )
        print(f"uncalibrated_worst_median_error_mm: {uf['med']:.3f}")
        print(f"uncalibrated_worst_p95_error_mm: {uf['p95']:.3f}")
        print(f"uncalibrated_worst_calibration: {uf['cov']:.2f}")
        print(f"uncalibrated_identified_share: {uf['share']:.2f}")
        print(f"compliance_median_rel_error: {un['arm_compliance']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

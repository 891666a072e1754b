"""Joint refinement (core/refine.py): exact kinematic data recovers every property, noisy data
within its reported std, outliers are trimmed, accepted samples follow the segmenter."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from propid.core.errors import ConfigError
from propid.core.ident.identify import identify
from propid.core.ident.refine import (
    ANGULAR_COMPLIANCE_PRIOR,
    RefineConfig,
    accepted_indices,
    lowest_corner_depth,
    refine,
    refine_data,
)
from propid.core.ident.segmenter import Interval
from propid.core.model.properties import Contact, Geometry
from propid.core.model.task import load_task
from propid.core.sim.kinematic import KinematicConfig, kinematic_trial

GEOMETRY = Geometry(
    peg_width=0.0131,
    peg_length=0.0512,
    table_slope=0.02,
    table_offset=-0.079,
    hole_corner_x=0.051,
    hole_corner_y=0.02 * 0.051 - 0.079,
    hole_right_wall=0.051 + 0.02 * (0.02 * 0.051 - 0.079) + 0.0265 * math.sqrt(1 + 0.02**2),
    hole_depth=0.024,
)


def _truth_data(trial, margin: int = 3) -> dict[Contact, np.ndarray]:
    """Rows per contact from the true labels (a few samples off each boundary)."""
    task = load_task(None)
    lab = trial.subtask
    rows: dict[Contact, list] = {}
    for i, s in enumerate(trial.samples):
        lo, hi = max(0, i - margin), min(len(lab), i + margin + 1)
        if np.any(lab[lo:hi] != lab[i]):
            continue
        spec = task.subtasks[int(lab[i]) - 1]
        r = (s.x, s.y, math.cos(s.theta), math.sin(s.theta), s.theta, s.fx, s.fy, s.torque)
        for c in spec.contacts:
            rows.setdefault(c, []).append(r)
    return {c: np.array(v) for c, v in rows.items()}


def test_exact_data_recovers_every_property() -> None:
    trial = kinematic_trial(KinematicConfig(geometry=GEOMETRY, noise=False))
    res = refine_data(_truth_data(trial), RefineConfig(std_floor=1e-12))
    assert res.ok, res.message
    # the kinematic arm is rigid: its compliance (unknown by default) comes out 0; exact
    # data have no torque, so the angular one stays at its prior (mean, std)
    truth = {**GEOMETRY.as_properties(), "arm_compliance": 0.0}
    ang = res.estimates.pop("arm_angular_compliance")
    assert (ang["value"], ang["std"]) == pytest.approx(ANGULAR_COMPLIANCE_PRIOR, rel=1e-9)
    assert set(res.estimates) == set(truth)
    for k, t in truth.items():
        assert abs(res.estimates[k]["value"] - t) < 1e-9, k


def test_noisy_data_within_reported_std() -> None:
    trial = kinematic_trial(KinematicConfig(geometry=GEOMETRY, seed=4))
    res = refine_data(_truth_data(trial))
    truth = GEOMETRY.as_properties()
    for k, t in truth.items():
        e = res.estimates[k]
        assert abs(e["value"] - t) <= 4 * e["std"], (k, e, t)
        assert e["std"] < 5e-4
    assert all(f >= 1.0 for f in res.inflation.values())


def test_outliers_are_trimmed() -> None:
    trial = kinematic_trial(KinematicConfig(geometry=GEOMETRY, noise=False))
    data = _truth_data(trial)
    table = data[Contact.CORNER_ON_TABLE].copy()
    table[::25, 1] += 0.003  # every 25th slide sample 3 mm off the table
    data[Contact.CORNER_ON_TABLE] = table
    res = refine_data(data, RefineConfig(std_floor=1e-12))
    assert res.counts["corner_on_table"] < len(table)
    assert abs(res.estimates["table_offset"]["value"] - GEOMETRY.table_offset) < 1e-6


def test_compliance_compensation_removes_the_deflection() -> None:
    trial = kinematic_trial(KinematicConfig(geometry=GEOMETRY, noise=False))
    data = _truth_data(trial)
    c = 2e-4  # m/N: measured = true − F_contact/k and F_contact = −f, so measured = true + c f
    for d in data.values():
        d[:, 0] += c * d[:, 5]
        d[:, 1] += c * d[:, 6]
    off = refine_data(data, RefineConfig(std_floor=1e-12, compliance=0.0))  # a rigid arm
    on = refine_data(data, RefineConfig(std_floor=1e-12, compliance=c))
    err_off = abs(off.estimates["table_offset"]["value"] - GEOMETRY.table_offset)
    err_on = abs(on.estimates["table_offset"]["value"] - GEOMETRY.table_offset)
    assert err_off > 1e-4 and err_on < 1e-9


def test_no_table_samples_is_not_ok() -> None:
    res = refine_data({Contact.HOLE_CORNER_ON_PEG_SIDE: np.zeros((40, 5))})
    assert not res.ok and res.estimates == {}


def test_accepted_indices_follow_windows_intervals_and_guard() -> None:
    st = [SimpleNamespace(stamp_ns=i, subtask=1 if i < 20 else 2, attempt=1,
                          accepted=(i == 30 or i == 45), skipped=(i == 27))
          for i in range(60)]  # fmt: skip
    iv = [Interval(subtask=1, name="a", start_ns=0, end_ns=20, attempt=1),
          Interval(subtask=2, name="b", start_ns=20, end_ns=50, attempt=1)]  # fmt: skip
    got = accepted_indices(st, iv, window=10, guard=2)
    # window of 10 good samples ending at 30 (27 skipped) → 20..30 less 27, clipped at 22;
    # window ending at 45 → 36..45, clipped at the end guard (< 48)
    assert got == {(2, 1): [22, 23, 24, 25, 26, 28, 29, 30, *range(36, 46)]}


def test_refine_after_identify_on_exact_trial() -> None:
    trial = kinematic_trial(KinematicConfig(geometry=GEOMETRY, noise=False))
    result = identify(trial.samples, keep_states=True)
    res = refine(trial.samples, result, config=RefineConfig(std_floor=1e-12))
    assert res.ok
    for k in ("peg_width", "peg_length", "table_offset", "hole_corner_x", "hole_right_wall"):
        assert abs(res.estimates[k]["value"] - GEOMETRY.as_properties()[k]) < 1e-6, k
    with pytest.raises(ConfigError):
        refine(trial.samples, identify(trial.samples))


def test_config_checks() -> None:
    for bad in ({"trim_sigma": 0.5}, {"passes": 0}, {"compliance": -1.0}, {"window": 0},
                {"boundary_guard": -1}, {"std_floor": math.nan}):  # fmt: skip
        with pytest.raises(ConfigError):
            RefineConfig(**bad)


def test_lowest_corner_depth() -> None:
    w, length, b0 = 0.012, 0.05, -0.08
    one = np.array([1.0])
    # upright peg, level table: both corners at Y − L, depth B − (Y − L)
    d = lowest_corner_depth(0.02 * one, -0.1 * one, one, 0 * one, w, length, 0.0, b0)
    assert d[0] == pytest.approx(b0 - (-0.1 - length), abs=1e-15)
    # tilted by θ: the right corner (x + w/2 cos θ + L sin θ, y + w/2 sin θ − L cos θ) is
    # deeper for θ < 0, the left one for θ > 0; on a sloped table distances are perpendicular
    th, m, x, y = 0.3, 0.05, 0.01, -0.12
    c, s = math.cos(th), math.sin(th)
    xl, yl = x - 0.5 * w * c + length * s, y - 0.5 * w * s - length * c
    xr, yr = x + 0.5 * w * c + length * s, y + 0.5 * w * s - length * c
    k = math.sqrt(1 + m * m)
    want = max((m * xl + b0 - yl) / k, (m * xr + b0 - yr) / k)
    assert (m * xl + b0 - yl) > (m * xr + b0 - yr)
    got = lowest_corner_depth(x * one, y * one, c * one, s * one, w, length, m, b0)
    assert got[0] == pytest.approx(want, abs=1e-15)
    got = lowest_corner_depth(x * one, y * one, c * one, -s * one, w, length, m, b0)
    xr2, yr2 = x + 0.5 * w * c - length * s, y - 0.5 * w * s - length * c
    assert got[0] == pytest.approx((m * xr2 + b0 - yr2) / k, abs=1e-15)


def test_side_on_wall_residual_is_zero_flush_and_pivoting_on_the_wall_top() -> None:
    from propid.core.ident.refine import constraint_residuals

    g = GEOMETRY
    p = g.as_properties()
    m, b0 = g.table_slope, g.table_offset
    hx = (g.hole_right_wall - m * b0) / (1 + m * m)
    hy = m * hx + b0
    rows = []
    for th in (math.atan(m), math.atan(m) - 0.02, math.atan(m) - 0.06):
        c, s = math.cos(th), math.sin(th)
        for v in (-0.03, -0.02):  # H_r on the right side, 20-30 mm above the tip's level
            x = hx - 0.5 * g.peg_width * c + v * s
            y = hy - 0.5 * g.peg_width * s - v * c
            rows.append((x, y, c, s, th))
    r = constraint_residuals(Contact.PEG_SIDE_ON_RIGHT_WALL, p, np.array(rows))
    assert np.max(np.abs(r)) < 1e-15

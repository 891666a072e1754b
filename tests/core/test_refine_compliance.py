"""Arm compliance, angular compliance and table friction as identified properties (issue 9):
exact data recover them to 1e-9, a constant push leaves c to its prior and widens the
geometry's std, bad force input and wrong-unit priors are refused or noted."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_refine import GEOMETRY, _truth_data  # tests/core/test_refine.py

from propid.core.errors import ConfigError
from propid.core.ident.friction import table_friction
from propid.core.ident.refine import RefineConfig, fit_values, force_variation, refine_data
from propid.core.model.properties import Contact
from propid.core.sim.kinematic import KinematicConfig, kinematic_trial

C, CT = 1.7e-4, 0.04  # m/N, rad/(N·m)
EXACT = RefineConfig(std_floor=0.0, force_smoothing=0)


def _deflected(varying: bool) -> dict[Contact, np.ndarray]:
    """Exact rows whose measured pose is the tip displaced by c·F (θ by c_θ·τ), with a
    push varying ±40 % at 0.5 Hz (or constant)."""
    data = _truth_data(kinematic_trial(KinematicConfig(geometry=GEOMETRY, noise=False)))
    out = {}
    for k, (c, d) in enumerate(data.items()):
        d = d.copy()
        n = len(d)
        ph = np.arange(n) * 0.02 * 2 * math.pi * 0.5 + k
        gain = 1.0 + (0.4 * np.sin(ph) if varying else 0.0)
        d[:, 5] = -0.3 * gain * (1 if varying else 1.0)
        d[:, 6] = -1.0 * gain
        d[:, 7] = 0.02 * (np.cos(1.3 * ph) if varying else 1.0)
        d[:, 0] += C * d[:, 5]
        d[:, 1] += C * d[:, 6]
        th = d[:, 4] + CT * d[:, 7]
        d[:, 2], d[:, 3], d[:, 4] = np.cos(th), np.sin(th), th
        out[c] = d
    return out


def test_exact_data_recover_compliances_and_geometry_to_1e_9() -> None:
    res = refine_data(_deflected(True), EXACT)
    assert res.ok, res.message
    truth = {**GEOMETRY.as_properties(), "arm_compliance": C, "arm_angular_compliance": CT}
    assert set(res.estimates) == set(truth)
    for k, t in truth.items():
        assert res.estimates[k]["value"] == pytest.approx(t, abs=1e-9), k
    assert res.notes == []


def test_the_values_alone_equal_the_refinements_on_exact_data() -> None:
    """``fit_values`` (the anchoring's refit: two passes, no covariance) recovers the same
    properties from the same exact rows; the pushes' force variation is what it gates on."""
    got = fit_values(_deflected(True), EXACT)
    assert got is not None
    truth = {**GEOMETRY.as_properties(), "arm_compliance": C, "arm_angular_compliance": CT}
    for k, t in truth.items():
        if k != "hole_width":  # derived: refine_data adds it, the anchoring derives it
            assert got[k] == pytest.approx(t, abs=1e-9), k
    forces = [(d[:, 5], d[:, 6]) for d in _deflected(True).values()]
    assert force_variation(forces) > 0.3  # ±40 %: an interquartile range of 0.57 over whole periods
    constant = [(d[:, 5], d[:, 6]) for d in _deflected(False).values()]
    assert force_variation(constant) == pytest.approx(0.0, abs=1e-12)
    assert force_variation([]) == 0.0
    assert fit_values({}, EXACT) is None


def test_constant_push_leaves_c_to_its_prior_and_widens_the_std() -> None:
    data = _deflected(False)
    prior = (1.0e-4, 0.5e-4)
    res = refine_data(data, RefineConfig(std_floor=0.0, force_smoothing=0,
                                         compliance_prior=prior))  # fmt: skip
    known = refine_data(data, RefineConfig(std_floor=0.0, force_smoothing=0, compliance=C,
                                           angular_compliance=CT))  # fmt: skip
    assert res.ok and known.ok
    assert any("constant" in n for n in res.notes)
    c = res.estimates["arm_compliance"]
    assert c["std"] == pytest.approx(prior[1], rel=0.05)  # nothing learned: the prior's spread
    # the offset absorbs c·fy: its std grows to about the prior's spread × |fy| (1 N)
    s_unknown = res.estimates["table_offset"]["std"]
    s_known = known.estimates["table_offset"]["std"]
    assert s_known < 1e-9 and s_unknown > 0.5 * prior[1] * 1.0
    err = abs(res.estimates["table_offset"]["value"] - GEOMETRY.table_offset)
    assert err <= 3 * s_unknown  # honest: the prior's bias is inside the error bar
    assert known.estimates["table_offset"]["value"] == pytest.approx(GEOMETRY.table_offset,
                                                                     abs=1e-9)  # fmt: skip


def test_missing_force_channel_is_noted_and_geometry_still_identified() -> None:
    data = {c: d[:, :5] for c, d in _deflected(False).items()}
    res = refine_data(data, RefineConfig(force_smoothing=0))
    assert res.ok and any("missing" in n for n in res.notes)
    assert res.estimates["arm_compliance"]["std"] == pytest.approx(
        RefineConfig().compliance_prior[1], rel=1e-6
    )
    assert "peg_width" in res.estimates


@pytest.mark.parametrize(
    "bad",
    [
        {"compliance": 0.2},  # 0.2 mm/N given as m/N
        {"compliance": -1e-4},
        {"compliance_std": 0.5},
        {"compliance_prior": (0.25, 0.1)},  # mm/N
        {"compliance_prior": (1e-4, 0.0)},
        {"angular_compliance": 50.0},
        {"force_smoothing": -1},
    ],
)
def test_wrong_units_and_bad_priors_are_config_errors(bad: dict) -> None:
    with pytest.raises(ConfigError):
        RefineConfig(**bad)


def test_given_compliance_with_std_is_a_prior_and_without_is_fixed() -> None:
    fixed, priors = RefineConfig(compliance=2e-4).compliance_terms()
    assert fixed == {"arm_compliance": 2e-4} and set(priors) == {"arm_angular_compliance"}
    fixed, priors = RefineConfig(compliance=2e-4, compliance_std=5e-5).compliance_terms()
    assert priors["arm_compliance"] == (2e-4, 5e-5) and "arm_compliance" not in fixed


def _slide(mu: float, drag: float, n: int = 400, eps: float = 0.0) -> np.ndarray:
    """Exact slide rows on y = Mx + B: the corner moves back and forth along the table,
    T = μ N sgn(v) + b v_tip with a varying normal load."""
    m, w, length = 0.03, 0.012, 0.05
    k = math.sqrt(1 + m * m)
    t = np.arange(n) * 0.02
    u = 0.02 * np.sin(2 * math.pi * 0.3 * t)  # along the table
    th = np.full(n, 0.4)
    c, s = np.cos(th), np.sin(th)
    cx, cy = u / k, m * u / k  # the corner on the table (B = 0)
    x = cx + 0.5 * w * c - length * s
    y = cy + 0.5 * w * s + length * c
    # the velocity along the table as the estimator measures it: central differences
    v = np.gradient(u, t)
    normal = 0.6 * (1 + 0.3 * np.sin(2 * math.pi * 0.7 * t))
    shape = np.sign(v) if eps == 0.0 else v / np.sqrt(v * v + eps * eps)
    tang = mu * normal * shape + drag * v
    fx = tang / k - normal * (-m / k)
    fy = tang * m / k - normal * (1 / k)
    rows = np.column_stack((x, y, c, s, th, fx, fy, np.zeros(n), t))
    return rows, m, w, length


def test_table_friction_from_exact_slide_to_1e_9() -> None:
    rows, m, w, length = _slide(0.27, 0.4)
    fit = table_friction(rows, m, w, length)
    assert fit is not None
    assert fit.mu == pytest.approx(0.27, abs=1e-9) and fit.drag == pytest.approx(0.4, abs=1e-9)
    assert fit.std < 1e-9


def test_regularised_friction_from_exact_slide_to_1e_9() -> None:
    """Friction turning viscous below ε = 5 mm/s (as simulators regularise Coulomb's): the
    profiled ε recovers μ exactly, where taking the sign would bias it low."""
    rows, m, w, length = _slide(0.27, 0.4, eps=5.0e-3)
    fit = table_friction(rows, m, w, length)
    assert fit is not None
    assert fit.mu == pytest.approx(0.27, abs=1e-9) and fit.drag == pytest.approx(0.4, abs=1e-9)
    assert fit.std < 1e-9


def test_table_friction_needs_sliding_samples() -> None:
    rows, m, w, length = _slide(0.2, 0.0)
    still = rows.copy()
    still[:, 0:2] = still[0, 0:2]
    assert table_friction(still, m, w, length) is None
    assert table_friction(rows[:, :8], m, w, length) is None  # no time column


def test_force_smoothing_stays_within_runs_of_any_length() -> None:
    """Runs of consecutive samples shorter than the window (accepted runs clipped by the
    guard) are smoothed by a window of their own length, or left as they are under 5
    samples; runs never mix; a force quadratic in time passes unchanged, ends included
    (no attenuation of the push, which a moving average has: it biased c high)."""
    from propid.core.ident.refine import smooth_forces

    lengths = (1, 2, 5, 8, 40)
    t = np.concatenate([np.arange(n) * 0.02 + 10.0 * k for k, n in enumerate(lengths)])
    d = np.zeros((len(t), 9))
    d[:, 8] = t
    d[:, 5] = 3.0  # constant: unchanged
    d[:, 6] = np.concatenate([np.full(n, float(k)) for k, n in enumerate(lengths)])
    d[:, 7] = (t % 10.0) ** 2 - 0.3 * t  # quadratic within each run
    out = smooth_forces(d, 15)
    assert out.shape == d.shape
    assert np.allclose(out[:, 5], 3.0) and np.allclose(out[:, 6], d[:, 6])  # no mixing
    assert np.allclose(out[:, 7], d[:, 7], atol=1e-12)
    # noise is reduced (quadratic Savitzky–Golay over 15: variance × 0.15 inside a run)
    rng = np.random.default_rng(3)
    noisy = d.copy()
    noisy[:, 5] += rng.normal(0.0, 1.0, len(d))
    inner = np.arange(len(d) - 33, len(d) - 7)
    assert np.std(smooth_forces(noisy, 15)[inner, 5] - 3.0) < 0.6 * np.std(noisy[inner, 5] - 3.0)
    # a sinusoid at the push's 0.8 Hz keeps its amplitude (a 7-sample mean lost 2 %)
    s = d.copy()
    s[:, 5] = np.sin(2.0 * np.pi * 0.8 * t)
    ratio = np.ptp(smooth_forces(s, 15)[inner, 5]) / np.ptp(s[inner, 5])
    assert abs(ratio - 1.0) < 2e-3

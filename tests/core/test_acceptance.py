"""Acceptance tests: config checks, α_R from a false-acceptance probability, the force gate,
the excitation bound and the χ² limits."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import chi2

from propid.core.errors import ConfigError
from propid.core.ident.acceptance import (
    ExcitationWindow,
    ForceGate,
    accept_fit,
    accept_single,
    alpha_from_false_accept,
    thresholds,
)
from propid.core.ident.config import SegmenterConfig, TestMode


def test_defaults_are_the_papers() -> None:
    c = SegmenterConfig()
    assert (c.window, c.alpha_r, c.beta_sigma, c.force_threshold) == (30, 0.99, 0.0008, -0.2)
    assert c.test_mode is TestMode.R2


@pytest.mark.parametrize(
    ("kw", "key"),
    [
        ({"window": 2}, "segmenter.window"),
        ({"alpha_r": 1.5}, "segmenter.alpha_r"),
        ({"false_accept_prob": 0.0}, "segmenter.false_accept_prob"),
        ({"beta_sigma": -1.0}, "segmenter.beta_sigma"),
        ({"force_threshold": 0.1}, "segmenter.force_threshold"),
        ({"max_cond": 0.5}, "segmenter.max_cond"),
        ({"test_mode": "bogus"}, "segmenter.test_mode"),
        ({"noise_std": math.nan}, "segmenter.noise_std"),
        ({"liftoff_samples": 0}, "segmenter.liftoff_samples"),
        ({"commit_lag": -1}, "segmenter.commit_lag"),
        ({"boundary_guard": 1.5}, "segmenter.boundary_guard"),
        ({"known_overlap": -1}, "segmenter.known_overlap"),
        ({"attempt_max_cond": 0.5}, "segmenter.attempt_max_cond"),
        ({"liftoff_clearance": -0.001}, "segmenter.liftoff_clearance"),
        ({"liftoff_clearance": math.inf}, "segmenter.liftoff_clearance"),
        ({"arm_stiffness_n_per_m": 0.0}, "segmenter.arm_stiffness_n_per_m"),
        ({"arm_stiffness_nm_per_rad": -20.0}, "segmenter.arm_stiffness_nm_per_rad"),
    ],
)
def test_config_refuses_bad_values(kw: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        SegmenterConfig(**kw)
    assert err.value.key == key


def test_test_mode_from_string() -> None:
    assert SegmenterConfig(test_mode="chi2").test_mode is TestMode.CHI2


def test_alpha_from_false_accept_matches_monte_carlo() -> None:
    """Under the null (τ independent of the regressors), P(R² ≥ α) = prob."""
    n, k, prob = 30, 4, 0.05
    alpha = alpha_from_false_accept(prob, n, k)
    rng = np.random.default_rng(3)
    trials = 4000
    hits = 0
    for _ in range(trials):
        a = np.c_[rng.normal(size=(n, k - 1)), np.ones(n)]
        y = rng.normal(size=n)
        th, *_ = np.linalg.lstsq(a, y, rcond=None)
        r = y - a @ th
        r2 = 1 - r @ r / np.sum((y - y.mean()) ** 2)
        hits += r2 >= alpha
    frac = hits / trials
    assert abs(frac - prob) < 4 * math.sqrt(prob * (1 - prob) / trials)
    # the paper's 0.99 corresponds to a tiny false-acceptance probability at n = 30, k = 4
    assert alpha_from_false_accept(1e-12, 30, 4) < 0.99


def test_thresholds_from_false_accept_and_chi2() -> None:
    c = SegmenterConfig(false_accept_prob=1e-3)
    th = thresholds(c, 4, True)
    assert th.r2_min == pytest.approx(alpha_from_false_accept(1e-3, 30, 4))
    c2 = SegmenterConfig(test_mode=TestMode.CHI2, noise_std=1e-4, chi2_reject_prob=0.01)
    th2 = thresholds(c2, 2, False)
    assert th2.ss_max == pytest.approx(1e-8 * chi2.ppf(0.99, 28))
    assert accept_fit(0.0, 0.5 * th2.ss_max, th2) and not accept_fit(1.0, 2 * th2.ss_max, th2)
    th3 = thresholds(SegmenterConfig(), 1, True)
    assert accept_single(0.0007, 0.0, lambda: 1.0, th3)
    assert not accept_single(0.0009, 0.0, lambda: 1.0, th3)
    assert not accept_single(0.0001, 0.0, lambda: 0.0, th3)  # a pause: no spread


def test_force_gate_filters_and_thresholds() -> None:
    g = ForceGate(5.0, 0.02, -0.2)
    assert not g.update(0.0)
    states = [g.update(-1.0) for _ in range(10)]
    assert states[-1] is True
    assert not g.update(5.0)  # a strong upward spike clears it at once
    a = 1 - math.exp(-2 * math.pi * 5.0 * 0.02)
    g.reset()
    g.update(0.0)
    g.update(-1.0)
    assert g.value == pytest.approx(-a)


def _cond_scaled(a: np.ndarray) -> float:
    return float(np.linalg.cond(a / np.linalg.norm(a, axis=0)))


@pytest.mark.parametrize("p", [2, 3, 4])
def test_excitation_bound_is_an_upper_bound_and_tight(p: int) -> None:
    rng = np.random.default_rng(p)
    w = 30
    e = ExcitationWindow(p, w)
    rows = []
    for i in range(2000):
        t = 0.5 + 0.2 * math.sin(0.05 * i) + 1e-3 * rng.normal()
        full = [0.001 * i % 0.03, 1.0, -math.sin(t), -math.cos(t)]
        row = tuple(full[:p]) if p != 2 else (math.cos(t), math.sin(t))
        rows.append(row)
        e.push(row, w)
        if i >= w and i % 97 == 0:
            true = _cond_scaled(np.array(rows[-w:]))
            b = e.bound()
            assert true * (1 - 1e-6) <= b <= p * true


def test_excitation_bound_inf_when_singular() -> None:
    e = ExcitationWindow(4, 30)
    for _ in range(30):
        e.push((0.01, 1.0, -0.5, -0.8), 30)  # a pause: identical rows
    assert e.bound() == math.inf


def test_a_slow_motion_many_sigmas_long_counts_as_moved_and_a_pause_does_not() -> None:
    """The σ test's "window moved": ≥ min_spread (0.5 mm), or ≥ min_spread_floor (0.1 mm)
    and ≥ min_spread_sigmas (5) × the fit's σ; None keeps the absolute test alone."""
    th = thresholds(SegmenterConfig(), 1, True)
    ok = lambda sigma, spread: accept_single(sigma, 0.0, lambda: spread**2, th)  # noqa: E731
    assert ok(2e-5, 6e-4)  # the absolute test
    assert ok(2e-5, 2e-4)  # a slow insertion: 0.2 mm, 10 σ
    assert not ok(5e-5, 2e-4)  # 0.2 mm is 4 σ only
    assert not ok(5e-6, 5e-5)  # a pause: 10 σ, but under the 0.1 mm floor
    assert not ok(9e-4, 6e-4)  # σ over β_σ
    paper = thresholds(SegmenterConfig(min_spread_sigmas=None), 1, True)
    assert not accept_single(2e-5, 0.0, lambda: 4e-8, paper)
    with pytest.raises(ConfigError, match="min_spread_sigmas"):
        SegmenterConfig(min_spread_sigmas=-1.0)

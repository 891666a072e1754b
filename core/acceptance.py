"""Window acceptance tests and the segmenter's configuration (paper §III-A, §IV-C).

- Force gate: windows are tested only while the low-pass-filtered vertical force estimate is
  below ``force_threshold`` (−0.2 N, paper §IV-C) for a whole window.
- R² test (paper eq. 7, corrected: R² = 1 − SS_res/SS_tot): accept when R² ≥ α_R, with α_R
  given (0.99) or derived from a false-acceptance probability: under the null of no
  correlation, with k regressors including a constant, R² ~ Beta((k−1)/2, (n−k)/2).
- σ test for a single unknown (paper eq. 17): window std ≤ β_σ (0.8 mm), and the window must
  move (spread ≥ ``min_spread``) — a pause is constant in any single unknown.
- χ² test (beyond the paper): SS_res ≤ σ_n² χ²_{n−p}(1 − p_reject), residuals against the
  sensor noise level; it does not reward large motion as R² does.
- Excitation: the column-scaled condition number of the window's Φ ≤ ``max_cond``.
- Residual test for a fully known contact: RMS residual ≤ ``residual_tol`` (R² mode) or the
  χ²_n bound on Σ r² (χ² mode).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

from scipy.stats import beta as beta_dist
from scipy.stats import chi2

from .errors import ConfigError


class TestMode(str, Enum):
    """Which acceptance test a fitted window uses."""

    R2 = "r2"
    CHI2 = "chi2"


@dataclass(frozen=True)
class SegmenterConfig:
    """Segmenter thresholds; SI units. Defaults are the paper's values where it gives one."""

    window: int = 30
    alpha_r: float = 0.99
    false_accept_prob: float | None = None
    beta_sigma: float = 0.0008
    force_threshold: float = -0.2
    force_cutoff_hz: float = 5.0
    max_cond: float = 1.0e4
    min_spread: float = 0.0005
    spread_lever: float = 0.05
    residual_tol: float = 0.001
    test_mode: TestMode = TestMode.R2
    noise_std: float = 5.0e-5
    chi2_reject_prob: float = 1.0e-3
    liftoff_samples: int = 10
    min_accepted: int = 30
    consistency_prob: float = 1.0e-3
    sample_period_s: float = 0.02

    def __post_init__(self) -> None:
        def bad(key: str, expected: str) -> ConfigError:
            return ConfigError(f"segmenter.{key}", expected, getattr(self, key))

        if not isinstance(self.window, int) or self.window < 5:
            raise bad("window", "an integer ≥ 5 (samples)")
        if not (0.0 < self.alpha_r < 1.0):
            raise bad("alpha_r", "a number in (0, 1)")
        if self.false_accept_prob is not None and not (0.0 < self.false_accept_prob < 1.0):
            raise bad("false_accept_prob", "None or a probability in (0, 1)")
        for key in (
            "beta_sigma",
            "force_cutoff_hz",
            "min_spread",
            "spread_lever",
            "residual_tol",
            "noise_std",
            "sample_period_s",
        ):
            v = getattr(self, key)
            if not isinstance(v, (int, float)) or not (v > 0.0 and math.isfinite(v)):
                raise bad(key, "a positive finite number (SI units)")
        if self.min_spread < 0:
            raise bad("min_spread", "a non-negative length (m)")
        if not (self.max_cond >= 1.0):
            raise bad("max_cond", "a condition number ≥ 1")
        if not math.isfinite(self.force_threshold) or self.force_threshold >= 0.0:
            raise bad("force_threshold", "a negative force (N)")
        if not isinstance(self.test_mode, TestMode):
            try:
                object.__setattr__(self, "test_mode", TestMode(self.test_mode))
            except ValueError:
                raise bad("test_mode", "'r2' or 'chi2'") from None
        for key in ("chi2_reject_prob", "consistency_prob"):
            if not (0.0 < getattr(self, key) < 1.0):
                raise bad(key, "a probability in (0, 1)")
        if not isinstance(self.liftoff_samples, int) or self.liftoff_samples < 1:
            raise bad("liftoff_samples", "an integer ≥ 1 (samples)")
        if not isinstance(self.min_accepted, int) or self.min_accepted < 1:
            raise bad("min_accepted", "an integer ≥ 1 (samples)")


def alpha_from_false_accept(prob: float, n: int, k: int) -> float:
    """α_R with P(R² ≥ α_R) = prob when τ is uncorrelated with k regressors (incl. a
    constant) over n samples: R² ~ Beta((k−1)/2, (n−k)/2) (paper §III-A step 4)."""
    if k < 2 or n <= k:
        raise ConfigError("segmenter.false_accept_prob", "k ≥ 2 regressors and n > k", (n, k))
    return float(beta_dist.isf(prob, (k - 1) / 2.0, (n - k) / 2.0))


@dataclass(frozen=True, slots=True)
class Thresholds:
    """Precomputed per-hypothesis limits, so the per-sample path is plain comparisons.

    ``r2_min``: R² ≥ (R² mode, p ≥ 2); ``sigma_max``: σ ≤ (R² mode, p = 1);
    ``ss_max``: SS_res ≤ (χ² mode); ``res_ss_max``: Σ r² ≤ for residual tests.
    """

    mode: TestMode
    r2_min: float
    sigma_max: float
    ss_max: float
    res_ss_max: float
    max_cond: float
    min_spread2: float


def thresholds(config: SegmenterConfig, n_params: int, has_intercept: bool) -> Thresholds:
    """Limits for a window of ``config.window`` samples and ``n_params`` unknowns."""
    n = config.window
    if config.false_accept_prob is not None and n_params >= 2:
        k = n_params if has_intercept else n_params + 1
        r2_min = alpha_from_false_accept(config.false_accept_prob, n, k)
    else:
        r2_min = config.alpha_r
    s2 = config.noise_std**2
    dof = max(n - n_params, 1)
    ss_max = s2 * float(chi2.ppf(1.0 - config.chi2_reject_prob, dof))
    if config.test_mode is TestMode.CHI2:
        res_ss_max = s2 * float(chi2.ppf(1.0 - config.chi2_reject_prob, n))
    else:
        res_ss_max = n * config.residual_tol**2
    return Thresholds(
        config.test_mode,
        r2_min,
        config.beta_sigma,
        ss_max,
        res_ss_max,
        config.max_cond,
        config.min_spread**2,
    )


def accept_fit(r2: float, ss_res: float, cond: float, th: Thresholds) -> bool:
    """p ≥ 2 unknowns: R² (or χ²) and excitation (nan R², e.g. SS_tot = 0, is a reject)."""
    if not (cond <= th.max_cond):
        return False
    if th.mode is TestMode.CHI2:
        return ss_res <= th.ss_max
    return r2 >= th.r2_min


def accept_single(sigma: float, ss_res: float, spread2: float, th: Thresholds) -> bool:
    """One unknown: σ ≤ β_σ (or χ²) and the window moved (spread² ≥ min_spread²)."""
    if not (spread2 >= th.min_spread2):
        return False
    if th.mode is TestMode.CHI2:
        return ss_res <= th.ss_max
    return sigma <= th.sigma_max


def accept_residual(ss: float, th: Thresholds) -> bool:
    """Fully known contact: Σ r² over the window within its bound."""
    return ss <= th.res_ss_max


class ForceGate:
    """First-order low-pass of the vertical force estimate and the contact threshold
    (paper §IV-C: carry ends when the filtered fy < −0.2 N)."""

    __slots__ = ("_a", "_thr", "value", "_primed")

    def __init__(self, cutoff_hz: float, period_s: float, threshold: float) -> None:
        self._a = 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * period_s)
        self._thr = threshold
        self.value = 0.0
        self._primed = False

    def reset(self) -> None:
        self.value = 0.0
        self._primed = False

    def update(self, fy: float) -> bool:
        """Filter one sample (N); True when in contact (filtered fy < threshold)."""
        if self._primed:
            self.value += self._a * (fy - self.value)
        else:
            self.value = fy
            self._primed = True
        return self.value < self._thr

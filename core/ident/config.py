"""The segmenter's configuration: every threshold of paper §III-A/§IV-C and of the parts
propid adds, SI units, checked at construction (errors name the key ``segmenter.<key>``).
What each test does with these values is in core/ident/acceptance.py.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from propid.core.errors import ConfigError


class TestMode(StrEnum):
    """Which acceptance test a fitted window uses."""

    __test__ = False  # not a pytest test class despite its name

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
    max_cond: float = 1.0e5
    attempt_max_cond: float = 1.0e4
    min_spread: float = 0.0005
    spread_lever: float = 0.05
    residual_tol: float = 0.0005
    test_mode: TestMode = TestMode.R2
    noise_std: float = 5.0e-5
    chi2_reject_prob: float = 1.0e-3
    liftoff_samples: int = 25
    liftoff_clearance: float = 0.002
    min_accepted: int = 30
    commit_lag: int | None = None
    boundary_guard: int | None = None
    consistency_prob: float = 1.0e-3
    sample_period_s: float = 0.02
    arm_stiffness_n_per_m: float | None = None
    arm_stiffness_nm_per_rad: float | None = None
    locate_sigma: float = 3.0
    locate_floor: float = 2.0e-5
    locate_force: float = 0.5
    locate_history: int | None = None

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
        if not (self.attempt_max_cond >= 1.0):
            raise bad("attempt_max_cond", "a condition number ≥ 1")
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
        if not (math.isfinite(self.liftoff_clearance) and self.liftoff_clearance >= 0.0):
            raise bad("liftoff_clearance", "a non-negative height (m)")
        if not isinstance(self.liftoff_samples, int) or self.liftoff_samples < 1:
            raise bad("liftoff_samples", "an integer ≥ 1 (samples)")
        if self.commit_lag is not None and (
            not isinstance(self.commit_lag, int) or self.commit_lag < 0
        ):
            raise bad("commit_lag", "None (= 2 × window) or an integer ≥ 0 (samples)")
        if self.boundary_guard is not None and (
            not isinstance(self.boundary_guard, int) or self.boundary_guard < 0
        ):
            raise bad("boundary_guard", "None (= window // 2) or an integer ≥ 0 (samples)")
        for key in ("arm_stiffness_n_per_m", "arm_stiffness_nm_per_rad"):
            v = getattr(self, key)
            if v is not None and (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not (v > 0.0 and math.isfinite(v))
            ):
                raise bad(key, "None (no compensation) or a positive finite stiffness (SI)")
        if not isinstance(self.min_accepted, int) or self.min_accepted < 1:
            raise bad("min_accepted", "an integer ≥ 1 (samples)")
        for key in ("locate_sigma", "locate_floor", "locate_force"):
            v = getattr(self, key)
            if (
                isinstance(v, bool)
                or not isinstance(v, (int, float))
                or not (v >= 0.0 and math.isfinite(v))
            ):
                raise bad(key, "a non-negative finite number (0 = boundary location off)")
        if self.locate_history is not None and (
            not isinstance(self.locate_history, int) or self.locate_history < self.window
        ):
            raise bad("locate_history", "None (= 4 × window) or an integer ≥ window (samples)")

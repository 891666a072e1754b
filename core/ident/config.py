"""The segmenter's configuration: every threshold of paper §III-A/§IV-C and of the parts
propid adds, SI units, checked at construction (errors name the key ``segmenter.<key>``).
What each test does with these values is in core/ident/acceptance.py.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

from propid.core.errors import ConfigError


class TestMode(StrEnum):
    """Which acceptance test a fitted window uses."""

    __test__ = False  # not a pytest test class despite its name

    R2 = "r2"
    CHI2 = "chi2"


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _positive(v: Any) -> bool:
    return _number(v) and v > 0.0


def _non_negative(v: Any) -> bool:
    return _number(v) and v >= 0.0


def _probability(v: Any) -> bool:
    return _number(v) and 0.0 < v < 1.0


def _count(minimum: int) -> Callable[[Any], bool]:
    return lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= minimum


def _optional(rule: Callable[[Any], bool]) -> Callable[[Any], bool]:
    return lambda v: v is None or rule(v)


@dataclass(frozen=True)
class SegmenterConfig:
    """Segmenter thresholds, SI units; the paper's values where it gives one (§III-A, §IV-C).
    Every field is checked at construction (:class:`ConfigError` names ``segmenter.<key>``).
    """

    #: Moving-window length n (samples, eq. 5).
    window: int = 30
    #: R² acceptance threshold α_R (eq. 7, corrected: R² = 1 − SS_res/SS_tot).
    alpha_r: float = 0.99
    #: Derive α_R from this false-acceptance probability instead (R² ~ Beta under the null).
    false_accept_prob: float | None = None
    #: σ threshold β_σ for a single unknown (m, eq. 17).
    beta_sigma: float = 0.0008
    #: Contact when the filtered vertical force is below this (N, §IV-C).
    force_threshold: float = -0.2
    #: Cut-off of the force gate's low-pass filter (Hz).
    force_cutoff_hz: float = 5.0
    #: Largest column-scaled condition number of a window's Φ (excitation).
    max_cond: float = 1.0e5
    #: Largest condition number of an attempt's accepted rows before it may decide an estimate.
    attempt_max_cond: float = 1.0e4
    #: A single unknown's window must move at least this far (m, spread of the tip).
    min_spread: float = 0.0005
    #: Or move at least ``min_spread_floor`` (m) and this many times the single unknown's
    #: own σ over the window: a slow insertion (2–5° in 2 s) moves 0.2–0.5 mm, 10× its σ,
    #: a pause moves its noise. None: ``min_spread`` only (the paper mode's decisions).
    min_spread_sigmas: float | None = 5.0
    min_spread_floor: float = 1.0e-4
    #: Lever arm ℓ turning angle into length in the spread (m).
    spread_lever: float = 0.05
    #: RMS residual tolerance of a fully known contact's window (m).
    residual_tol: float = 0.0005
    #: Acceptance test of fitted windows: R² (the paper's) or χ² against the sensor noise.
    test_mode: TestMode = TestMode.R2
    #: Sensor noise std for the χ² test (m).
    noise_std: float = 5.0e-5
    #: χ² test's false-rejection probability.
    chi2_reject_prob: float = 1.0e-3
    #: Samples with the gate off that make a lift-off (release or retry).
    liftoff_samples: int = 25
    #: A retry needs the peg's lowest corner this far above the table (m).
    liftoff_clearance: float = 0.002
    #: Committed samples before a subtask's estimate is substituted and the next is tested
    #: (waived once its windows stop passing with the force on: it has all it will get).
    min_accepted: int = 30
    #: Samples an accepted sample waits before it is committed (None: 2 windows).
    commit_lag: int | None = None
    #: Samples left out of both subtasks at a boundary (None: half a window).
    boundary_guard: int | None = None
    #: Samples by which the window of a next subtask whose contacts are all known
    #: (residual tests only: the insertion complete, held still) may overlap the current
    #: subtask's last accepted window once the current fails (None: the boundary guard;
    #: 0: no overlap, as for a subtask with parameters to fit). The seat's single test
    #: passes windows that still hold some of its motion, up to a window into the still
    #: phase; without the overlap a 1 s complete after a 1.2 s seat was missed
    #: (docs/segmenter.md).
    known_overlap: int | None = None
    #: Attempts are pooled when consistent at this probability (Mahalanobis test).
    consistency_prob: float = 1.0e-3
    #: Sample period of the stream (s).
    sample_period_s: float = 0.02
    #: The arm's stiffness k (N/m): the tip is taken at X − fx/k, Y − fy/k (None: rigid).
    arm_stiffness_n_per_m: float | None = None
    #: The arm's angular stiffness k_θ (N·m/rad): θ − τ/k_θ (None: rigid).
    arm_stiffness_nm_per_rad: float | None = None
    #: Boundary location: robust std per sample of the walk-back (0: off).
    locate_sigma: float = 3.0
    #: Boundary location: smallest residual scale (m), about the encoders' noise.
    locate_floor: float = 2.0e-5
    #: Boundary location of force-gated transitions: share of ``force_threshold`` (0: off).
    locate_force: float = 0.5
    #: Samples held for boundary location (None: 4 windows).
    locate_history: int | None = None
    #: A sample in contact this far (m) off its track, and back at the next sample, is a
    #: one-sample outlier: held a sample, then dropped and counted (core/ident/outliers.py;
    #: clean data stay under 0.26 mm). None: no outlier check (the paper's decisions).
    outlier_threshold: float | None = 1.0e-3
    #: The same for the angle θ (rad; clean data stay under 0.5°).
    outlier_angle_threshold: float = 0.03
    #: Refuse a transition whose window estimates contradict what is known
    #: (core/ident/plausibility.py).
    plausibility: bool = True
    #: How far off the table line the hole's top corner may be (m).
    plausible_table_tol: float = 0.003
    #: A refused transition is tested again at the anchoring refit's values from the
    #: cycle's rows and the candidate window's, the compliance unknown (the earlier
    #: estimates the refusal came from may carry the arm's deflection); needs the refit.
    second_opinion: bool = True
    #: Substitute the chain solved jointly (core/ident/anchor.py) for the chained values
    #: in the test of a contact subtask after this many subtasks with estimates (0: never,
    #: the paper's chained substitution only).
    anchor_after: int = 3
    #: Where the samples are not corrected for the arm's compliance (no arm stiffness
    #: given) and the contact force varies, the anchoring refits the recorded rows with the
    #: compliance unknown (core/ident/anchor.py; the segmenter then records every sample,
    #: ~1.4 µs and 68 B each). False: the joint solve only.
    anchor_refit: bool = True
    #: Correct the live tests for the compliance the refit found, from the next subtask on
    #: (the held samples too; kept for the stream: the arm's). False: the live tests stay
    #: uncorrected (the refit's values still substituted).
    learn_compliance: bool = True
    #: Publish provisional transitions before the full test (core/ident/provisional.py);
    #: False gives the paper's decisions only.
    fast_path: bool = True
    #: The fast path's short window for the next subtask's test (samples).
    fast_window: int = 5
    #: σ threshold of a single unknown over the short window (m): a slow motion keeps the
    #: unknown within β_σ over a few samples, so the short test needs about the noise level.
    fast_beta_sigma: float = 6.0e-5
    #: RMS residual tolerance of a fully known contact over the short window (m).
    fast_residual_tol: float = 1.5e-4
    #: Raw force samples on the contact side that make a provisional contact.
    fast_force_samples: int = 3
    #: Raw force samples off the contact side that make a provisional release.
    fast_release_samples: int = 3
    #: CUSUM drift κ per sample (units of the residual's variance: z = r²/s²).
    fast_cusum_drift: float = 9.0
    #: Largest z one sample adds to the CUSUM (an outlier alone cannot alarm).
    fast_cusum_clip: float = 100.0
    #: CUSUM alarm limit h.
    fast_cusum_limit: float = 250.0
    #: A provisional transition not confirmed within this many samples is retracted.
    fast_confirm_samples: int = 150

    def __post_init__(self) -> None:
        if not isinstance(self.test_mode, TestMode):
            try:
                object.__setattr__(self, "test_mode", TestMode(self.test_mode))
            except ValueError:
                raise ConfigError("segmenter.test_mode", "'r2' or 'chi2'", self.test_mode) from None
        for key, (ok, expected) in _RULES.items():
            if not ok(getattr(self, key)):
                raise ConfigError(f"segmenter.{key}", expected, getattr(self, key))
        if self.fast_window > self.window:
            raise ConfigError(
                "segmenter.fast_window",
                f"an integer in [3, window = {self.window}]",
                self.fast_window,
            )
        if self.locate_history is not None and self.locate_history < self.window:
            raise ConfigError(
                "segmenter.locate_history",
                "None (= 4 × window) or an integer ≥ window (samples)",
                self.locate_history,
            )


_POSITIVE = (_positive, "a positive finite number (SI units)")
_LOCATE = (_non_negative, "a non-negative finite number (0 = boundary location off)")
_STIFFNESS = (
    _optional(_positive),
    "None (no compensation) or a positive finite stiffness (SI)",
)

#: Each field's check and the form it expects, in the order they are checked.
_RULES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "window": (_count(5), "an integer ≥ 5 (samples)"),
    "alpha_r": (_probability, "a number in (0, 1)"),
    "false_accept_prob": (_optional(_probability), "None or a probability in (0, 1)"),
    "beta_sigma": _POSITIVE,
    "force_cutoff_hz": _POSITIVE,
    "min_spread": _POSITIVE,
    "min_spread_sigmas": (_optional(_positive), "None (off) or a number > 0 (σ)"),
    "min_spread_floor": _POSITIVE,
    "spread_lever": _POSITIVE,
    "residual_tol": _POSITIVE,
    "noise_std": _POSITIVE,
    "sample_period_s": _POSITIVE,
    "max_cond": (lambda v: _number(v) and v >= 1.0, "a condition number ≥ 1"),
    "attempt_max_cond": (lambda v: _number(v) and v >= 1.0, "a condition number ≥ 1"),
    "force_threshold": (lambda v: _number(v) and v < 0.0, "a negative force (N)"),
    "chi2_reject_prob": (_probability, "a probability in (0, 1)"),
    "consistency_prob": (_probability, "a probability in (0, 1)"),
    "liftoff_clearance": (_non_negative, "a non-negative height (m)"),
    "liftoff_samples": (_count(1), "an integer ≥ 1 (samples)"),
    "commit_lag": (_optional(_count(0)), "None (= 2 × window) or an integer ≥ 0 (samples)"),
    "boundary_guard": (
        _optional(_count(0)),
        "None (= window // 2) or an integer ≥ 0 (samples)",
    ),
    "known_overlap": (
        _optional(_count(0)),
        "None (= the boundary guard) or an integer ≥ 0 (samples)",
    ),
    "arm_stiffness_n_per_m": _STIFFNESS,
    "arm_stiffness_nm_per_rad": _STIFFNESS,
    "min_accepted": (_count(1), "an integer ≥ 1 (samples)"),
    "locate_sigma": _LOCATE,
    "locate_floor": _LOCATE,
    "locate_force": _LOCATE,
    "locate_history": (
        _optional(_count(1)),
        "None (= 4 × window) or an integer ≥ window (samples)",
    ),
    "outlier_threshold": (_optional(_positive), "None (off) or a positive distance (m)"),
    "outlier_angle_threshold": (_positive, "a positive angle (rad)"),
    "plausibility": (lambda v: isinstance(v, bool), "true or false"),
    "plausible_table_tol": _POSITIVE,
    "second_opinion": (lambda v: isinstance(v, bool), "true or false"),
    "anchor_after": (_count(0), "an integer ≥ 0 (subtasks; 0 = off)"),
    "anchor_refit": (lambda v: isinstance(v, bool), "true or false"),
    "learn_compliance": (lambda v: isinstance(v, bool), "true or false"),
    "fast_path": (lambda v: isinstance(v, bool), "true or false"),
    "fast_window": (_count(3), "an integer in [3, window] (samples)"),
    "fast_beta_sigma": _POSITIVE,
    "fast_residual_tol": _POSITIVE,
    "fast_force_samples": (_count(1), "an integer ≥ 1 (samples)"),
    "fast_release_samples": (_count(1), "an integer ≥ 1 (samples)"),
    "fast_cusum_drift": _POSITIVE,
    "fast_cusum_clip": _POSITIVE,
    "fast_cusum_limit": _POSITIVE,
    "fast_confirm_samples": (_count(1), "an integer ≥ 1 (samples)"),
}

"""Window acceptance tests (paper §III-A, §IV-C); the thresholds are SegmenterConfig's
(core/ident/config.py).

- Force gate: windows are tested only while the low-pass-filtered vertical force estimate is
  below ``force_threshold`` (−0.2 N, paper §IV-C) for a whole window.
- R² test (paper eq. 7, corrected: R² = 1 − SS_res/SS_tot): accept when R² ≥ α_R, with α_R
  given (0.99) or derived from a false-acceptance probability: under the null of no
  correlation, with k regressors including a constant, R² ~ Beta((k−1)/2, (n−k)/2).
- σ test for a single unknown (paper eq. 17): window std ≤ β_σ (0.8 mm), and the window must
  move (spread ≥ ``min_spread``, or ≥ ``min_spread_floor`` and ``min_spread_sigmas`` times
  its σ) — a pause is constant in any single unknown.
- χ² test (beyond the paper): SS_res ≤ σ_n² χ²_{n−p}(1 − p_reject), residuals against the
  sensor noise level; it does not reward large motion as R² does.
- Excitation: the column-scaled condition number of the window's Φ ≤ ``max_cond``; and of
  a whole attempt's accepted rows ≤ ``attempt_max_cond`` before that attempt may decide an
  estimate (estimator.pool): a retry's straight slide passes the windows' consistency test
  (its rows lie on the table) but does not determine w, L (docs/tuning.md has the values
  measured).
- Residual test for a fully known contact: RMS residual ≤ ``residual_tol`` (both modes: the
  residual carries the known properties' estimation error as well as sensor noise).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

from scipy.stats import beta as beta_dist
from scipy.stats import chi2

from propid.core.errors import ConfigError
from propid.core.ident.config import SegmenterConfig, TestMode
from propid.core.ident.excitation_kernels import EXCITATION_KERNELS
from propid.core.ident.ls_loops import cholesky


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
    ``ss_max``: SS_res ≤ (χ² mode); ``res_ss_max``: Σ r² ≤ for residual tests (n·tol²).
    """

    mode: TestMode
    r2_min: float
    sigma_max: float
    ss_max: float
    res_ss_max: float
    max_cond: float
    min_spread2: float
    #: The relative "window moved" test: spread² ≥ floor² and ≥ k² σ² (k² 0: off).
    floor_spread2: float = math.inf
    spread_sigmas2: float = 0.0


@lru_cache(maxsize=256)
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
    # Residual tests of known contacts use the RMS tolerance in both modes: their residuals
    # carry the known properties' estimation error, not only sensor noise.
    res_ss_max = n * config.residual_tol**2
    return Thresholds(
        config.test_mode,
        r2_min,
        config.beta_sigma,
        ss_max,
        res_ss_max,
        config.max_cond,
        config.min_spread**2,
        config.min_spread_floor**2 if config.min_spread_sigmas is not None else math.inf,
        config.min_spread_sigmas**2 if config.min_spread_sigmas is not None else 0.0,
    )


def accept_fit(r2: float, ss_res: float, th: Thresholds) -> bool:
    """p ≥ 2 unknowns: R² ≥ α_R (or χ²); a nan R² (SS_tot = 0) is a reject. The excitation
    check (:class:`ExcitationWindow`) comes on top."""
    if th.mode is TestMode.CHI2:
        return ss_res <= th.ss_max
    return r2 >= th.r2_min


def accept_single(
    sigma: float, ss_res: float, spread2: Callable[[], float], th: Thresholds
) -> bool:
    """One unknown: σ ≤ β_σ (or χ²) and the window moved: spread² ≥ min_spread², or
    ≥ floor² and ≥ k² σ² (m²; a slow motion many times the fit's own scatter, not a
    pause's noise; ``spread2`` is called only when the σ test passes)."""
    ok = ss_res <= th.ss_max if th.mode is TestMode.CHI2 else sigma <= th.sigma_max
    if not ok:
        return False
    s2 = spread2()
    return s2 >= th.min_spread2 or (s2 >= th.floor_spread2 and s2 >= th.spread_sigmas2 * sigma**2)


def accept_residual(ss: float, th: Thresholds) -> bool:
    """Fully known contact: Σ r² over the window within its bound."""
    return ss <= th.res_ss_max


class ForceGate:
    """First-order low-pass of the vertical force estimate and the contact threshold
    (paper §IV-C: carry ends when the filtered fy < −0.2 N). ``alpha``, ``threshold``,
    ``value`` and ``primed`` are public: the segmenter inlines :meth:`update`."""

    __slots__ = ("alpha", "threshold", "value", "primed")

    def __init__(self, cutoff_hz: float, period_s: float, threshold: float) -> None:
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * period_s)
        self.threshold = threshold
        self.value = 0.0
        self.primed = False

    def reset(self) -> None:
        self.value = 0.0
        self.primed = False

    def update(self, fy: float) -> bool:
        """Filter one sample (N); True when in contact (filtered fy < threshold)."""
        if self.primed:
            self.value += self.alpha * (fy - self.value)
        else:
            self.value = fy
            self.primed = True
        return self.value < self.threshold


class ExcitationWindow:
    """Sliding Gram matrix G = ΦᵀΦ of the window (plain floats, its upper triangle row by
    row in ``g``, recomputed from the ring every ``refresh`` samples to bound rounding
    drift); ``bound()`` is a cheap upper bound on the 2-norm condition number of the
    column-scaled Φ, so a window passing ``bound() ≤ max_cond`` is never ill-conditioned.

    With C = D⁻¹ᐟ² G D⁻¹ᐟ² (unit diagonal) = L Lᵀ: λ_max ≤ max_i Σ_j |C_ij| (Gershgorin) and
    1/λ_min ≤ trace(C⁻¹) = ‖L⁻¹‖_F², so cond² ≤ Gershgorin · ‖L⁻¹‖_F² (≤ p² cond², in
    practice within a few per cent)."""

    __slots__ = ("p", "g", "rows", "head", "count", "refresh", "_pairs", "_zero", "_push", "_bound")

    def __init__(self, p: int, window: int) -> None:
        self.p = p
        self.g = [0.0] * (p * (p + 1) // 2)
        self.rows: list[tuple[float, ...]] = []
        self.head = 0
        self.count = 0
        self.refresh = 4 * window
        self._pairs = [(i, j) for i in range(p) for j in range(i, p)]  # g's (row, column)
        self._zero = (0.0,) * p
        # the straight-line arithmetic of p = 4 and p = 2 (same bits), else the loops
        kernel = EXCITATION_KERNELS.get(p)
        self._push = self._pushed if kernel is None else kernel.push
        self._bound = self._bound_loops if kernel is None else kernel.bound

    def push(self, phi: tuple[float, ...], window: int) -> None:
        """Add the row φ (its first p entries), dropping the oldest once ``window`` are held."""
        rows = self.rows
        if len(rows) < window:
            rows.append(phi)
            old = self._zero
        else:
            h = self.head
            old = rows[h]
            rows[h] = phi
            self.head = h + 1 if h + 1 < window else 0
            self.count += 1
            if self.count >= self.refresh:
                self.count = 0
                self._recompute()
                return
        self.g = self._push(self.g, phi, old)

    def _pushed(self, g: list[float], a: tuple[float, ...], b: tuple[float, ...]) -> list[float]:
        """G + a aᵀ − b bᵀ (upper triangle)."""
        return [gk + a[i] * a[j] - b[i] * b[j] for gk, (i, j) in zip(g, self._pairs, strict=True)]

    def _recompute(self) -> None:
        g = [0.0] * len(self.g)
        for r in self.rows:
            g = self._push(g, r, self._zero)
        self.g = g

    def bound(self) -> float:
        """Upper bound on cond(column-scaled Φ); inf when (numerically) singular."""
        return self._bound(self.g)

    def _bound_loops(self, g: list[float]) -> float:
        p = self.p
        c = [[1.0] * p for _ in range(p)]  # C = D^(-1/2) G D^(-1/2)
        scale = []
        for k, (i, j) in enumerate(self._pairs):
            if i == j:
                if not g[k] > 0.0:
                    return math.inf
                scale.append(1.0 / math.sqrt(g[k]))
        for k, (i, j) in enumerate(self._pairs):
            if i != j:
                c[i][j] = c[j][i] = g[k] * scale[i] * scale[j]
        lmax = max(_abs_row_sum(ci) for ci in c)  # Gershgorin: λ_max ≤ max_i Σ_j |C_ij|
        low = cholesky(c, p, 1e-15)
        if low is None:
            return math.inf
        return math.sqrt(lmax * _inverse_frobenius2(low))


def _abs_row_sum(row: list[float]) -> float:
    """Σ_j |row_j|, left to right."""
    acc = abs(row[0])
    for v in row[1:]:
        acc += abs(v)
    return acc


def _inverse_frobenius2(low: list[list[float]]) -> float:
    """‖L⁻¹‖_F² for lower-triangular L: column j of X = L⁻¹ by forward substitution,
    X_ij = (δ_ij − Σ_{j ≤ m < i} L_im X_mj) / L_ii, its squares summed column by column."""
    p = len(low)
    total = 0.0
    for j in range(p):
        col = [0.0] * p  # X_mj, m ≥ j
        for i in range(j, p):
            acc = 1.0 if i == j else 0.0
            for m in range(j, i):
                acc -= low[i][m] * col[m]
            col[i] = acc / low[i][i]
            total += col[i] * col[i]
    return total

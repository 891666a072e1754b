"""The table's Coulomb friction coefficient from the slide (issue 9).

While c_left slides on the table (corner_on_table, docs/model.md), the controller's force F
balances the table's reaction N n − μ N sgn(v_c) t and the arm's own viscous drag b v_tip
(quasi-static; n, t the table's normal and tangent, v_c the corner's and v_tip the tip's
velocity along t). With N = −F·n and T = F·t:

    T = μ · N v_c/√(v_c² + ε²) + b · v_tip                                  (friction fit)

(ε = 0: N sgn(v_c), pure Coulomb), fitted by least squares over the samples that slide
(|v_c| ≥ ``SLIDE_SPEED``, or ``MIN_SPEED`` when too few do) under load
(N ≥ ``MIN_NORMAL``), ε the grid value of least residual (``SLIP_VELOCITIES``);
velocities are central differences of the compliance-corrected poses of consecutive
samples. The std is the fit's, inflated by the
residuals' autocorrelation time, with the spread of μ over the ε within one σ of the best
(profile) in quadrature.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: Corner speeds (m/s) taken as sliding: below 10 mm/s the friction's dependence on speed
#: (pre-sliding, Stribeck, a simulator's regularisation) and the central differences' noise
#: (about 1 mm/s from 30 µm counts over 40 ms) bias μ low (docs/tuning.md); a slide with
#: too few such samples falls back to ``MIN_SPEED``.
SLIDE_SPEED = 1.0e-2
#: Slower corner speeds (m/s) are never taken as sliding (stiction, sign noise).
MIN_SPEED = 2.0e-3
#: Lighter loads (N) are not taken as in contact.
MIN_NORMAL = 0.05
#: Fewest sliding samples for an estimate.
MIN_SAMPLES = 20
#: Regularisation velocities ε (m/s) tried for the friction's shape v/√(v² + ε²) (0: the
#: sign, pure Coulomb): below ε friction turns viscous (a real contact's pre-sliding, and
#: how simulators regularise Coulomb friction); taking the sign there biases μ low (by
#: 8–18 % against the simulator's ε = 5 mm/s, core/sim/contact.py).
SLIP_VELOCITIES = (0.0, 0.5e-3, 1.0e-3, 2.0e-3, 3.0e-3, 4.0e-3, 5.0e-3, 6.5e-3, 8.0e-3, 1.0e-2,
                   1.3e-2, 1.6e-2, 2.0e-2)  # fmt: skip


@dataclass(frozen=True)
class FrictionFit:
    """μ and its std, the viscous drag b (N·s/m) and the samples used."""

    mu: float
    std: float
    drag: float
    n: int


def autocorr_inflation(r: np.ndarray) -> float:
    """Integrated autocorrelation time 1 + 2 Σ ρ_k of a residual series (ρ_k summed while
    > 0.05, k < n/4): the variance inflation of a mean of serially correlated samples."""
    n = r.size
    if n < 8:
        return 1.0
    z = r - r.mean()
    den = float(z @ z)
    if den <= 0:
        return 1.0
    tau = 1.0
    for k in range(1, n // 4):
        rho = float(z[k:] @ z[:-k]) / den
        if rho < 0.05:
            break
        tau += 2.0 * rho
    return tau


def table_friction(
    rows: np.ndarray, slope: float, peg_width: float, peg_length: float
) -> FrictionFit | None:
    """μ from table-contact rows [x, y, cos θ, sin θ, θ, fx, fy, τ, t] (poses already
    compliance-corrected; t in s), or None when too few samples slide under load.

    Parameters
    ----------
    rows : accepted samples of the slide, in time order.
    slope : table slope M.
    peg_width, peg_length : w, L (m), for the corner c_left = tip + R(θ)(−w/2, −L).
    """
    if rows.ndim != 2 or rows.shape[0] < 3 or rows.shape[1] < 9:
        return None
    k = math.sqrt(1.0 + slope * slope)
    tx, ty = 1.0 / k, slope / k
    x, y, c, s, t = rows[:, 0], rows[:, 1], rows[:, 2], rows[:, 3], rows[:, 8]
    u_tip = x * tx + y * ty
    cxl = x - 0.5 * peg_width * c + peg_length * s
    cyl = y - 0.5 * peg_width * s - peg_length * c
    u_c = cxl * tx + cyl * ty
    dt = np.diff(t)
    step = float(np.median(dt)) if dt.size else 0.0
    if not step > 0.0:
        return None
    # central differences where both neighbours are the next/previous sample
    ok = (dt[:-1] > 0) & (dt[:-1] < 1.5 * step) & (dt[1:] > 0) & (dt[1:] < 1.5 * step)
    span = t[2:] - t[:-2]
    v_c = (u_c[2:] - u_c[:-2]) / np.where(ok, span, 1.0)
    v_tip = (u_tip[2:] - u_tip[:-2]) / np.where(ok, span, 1.0)
    f = rows[1:-1]
    normal = -(f[:, 5] * -ty + f[:, 6] * tx)
    tangential = f[:, 5] * tx + f[:, 6] * ty
    loaded = ok & (normal >= MIN_NORMAL)
    use = loaded & (np.abs(v_c) >= SLIDE_SPEED)
    if int(use.sum()) < MIN_SAMPLES:  # a slow slide: down to the stiction limit
        use = loaded & (np.abs(v_c) >= MIN_SPEED)
    n = int(use.sum())
    if n < MIN_SAMPLES:
        return None
    b = tangential[use]
    fits = [_fit_shape(normal[use], v_c[use], v_tip[use], b, eps) for eps in SLIP_VELOCITIES]
    ss_best, a, sol, r = min(fits, key=lambda f: f[0])
    dof = max(n - 3, 1)
    infl = autocorr_inflation(r)
    var = ss_best / dof * infl
    try:
        cov = np.linalg.inv(a.T @ a) * var
    except np.linalg.LinAlgError:
        return None
    # ε is profiled: every ε within one σ of the best (Δχ² ≤ 1 at the inflated variance)
    # could be the contact's, and its μ spread enters the std
    near = [f[2][0] for f in fits if f[0] - ss_best <= var]
    spread = 0.5 * (max(near) - min(near))
    std = math.sqrt(max(float(cov[0, 0]), 0.0) + spread**2)
    return FrictionFit(float(sol[0]), std, float(sol[1]), n)


def _fit_shape(
    normal: np.ndarray, v_c: np.ndarray, v_tip: np.ndarray, t: np.ndarray, eps: float
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """(Σ r², regressors, [μ, b], r) of the friction fit at one regularisation ε (m/s)."""
    shape = np.sign(v_c) if eps == 0.0 else v_c / np.sqrt(v_c * v_c + eps * eps)
    a = np.column_stack((normal * shape, v_tip))
    sol, *_ = np.linalg.lstsq(a, t, rcond=None)
    r = t - a @ sol
    return float(r @ r), a, sol, r

"""A slide whose rocking determines three of its four parameters, completed by the insertion.

The slide's rows Y = [X, 1, −sin θ, −cos θ]·[M, B, a, b] (docs/model.md ``corner_on_table``) see
a rocking of a degree or two only to first order: sin θ and cos θ are then linear in δθ,
so 1, sin θ and cos θ span two directions, not three. The fit determines M, the line's
height at the slide's angle θ_s and its slope in θ, but not the fourth direction: the
column-scaled factor has one singular value 10⁻³–10⁻⁵ of the others (the ``weak_rocking``
style of core/sim/styles.py: 3.7·10⁻⁵ against 0.02 over its first 94 samples). The fits
as good as the best lie on a line θ0 + s·v, v the weakest right singular vector: to first
order the peg's bottom corner moving along the world vertical with the table (w by
−2 s sin θ_s, L by −s cos θ_s, B by s at M = 0).

The 1-contact insertion sees s. Its hole corner (α, β) lies on the peg's left side x_T = −w/2
(docs/model.md eq. 16) and on the table line β = Mα + B (the hole is cut in the table), so
X cos θ + Y sin θ = α (cos θ + M sin θ) + B(s) sin θ + w(s)/2, linear in α and, to first
order, in s: the peg's turn away from θ_s determines s. :func:`fit_insertion` fits it
over a window (Gauss–Newton in s, exact at the solution); the segmenter's second opinion
(core/ident/second_opinion.py) takes the transition on it and substitutes the values.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from propid.core.ident.estimator import LSAccumulator
from propid.core.model.properties import Contact
from propid.core.model.regressors import MODELS

#: Gauss–Newton steps in s: the properties are linear in s but for w, L through M (the
#: weakest direction moves M by ~10⁻⁴ per unit s), so two steps leave rounding only.
_STEPS = 3

#: The keys of a valley's values, the slide's properties (docs/model.md).
SLIDE_KEYS = ("table_slope", "table_offset", "peg_width", "peg_length")


@dataclass(frozen=True)
class Valley:
    """The slide's equally good fits θ0 + s·v (SI: [M, B, a, b]), the spread of its
    singular values (``cond3``: of the three determined directions) and the rows' count."""

    theta0: tuple[float, ...]
    v: tuple[float, ...]
    cond3: float
    n: int

    def pseudo_row(self, s: float, weight: float) -> tuple[tuple[float, ...], float]:
        """A row (φ, τ) that, added to the slide's, pins its valley at s with the weight
        ``weight`` (1/σ_s in units of the slide's residual std): φ = weight · v/|v|², so
        φ·(θ0 + s v) = τ."""
        vv = sum(b * b for b in self.v)
        phi = tuple(weight * b / vv for b in self.v)
        tau = sum(p * (a + s * b) for p, a, b in zip(phi, self.theta0, self.v, strict=True))
        return phi, tau

    def values(self, s: float) -> dict[str, float]:
        """The slide's properties at s (SI)."""
        props = MODELS[Contact.CORNER_ON_TABLE].to_props
        assert props is not None
        t = tuple(a + s * b for a, b in zip(self.theta0, self.v, strict=True))
        return dict(zip(SLIDE_KEYS, props(t, ()), strict=True))


def valley(acc: LSAccumulator, max_cond: float) -> Valley | None:
    """The valley of a slide accumulator whose column-scaled condition exceeds ``max_cond``
    while its other three directions are within it; None when the fit determines all four
    (its estimate stands), more than one direction is missing, or it has too few rows."""
    if acc.p != 4 or acc.n <= acc.p:
        return None
    r = np.array(acc.r, float)
    z = np.array([zi[0] for zi in acc.z], float)
    norms = np.sqrt((r * r).sum(axis=0))
    if not (np.all(np.isfinite(norms)) and float(norms.min()) > 0.0):
        return None
    u, sv, vt = np.linalg.svd(r / norms)
    if not sv[-2] > 0.0 or sv[0] / sv[-2] > max_cond:
        return None
    if sv[-1] > 0.0 and sv[0] / sv[-1] <= max_cond:
        return None
    c = u.T @ z
    scaled = sum(c[i] / sv[i] * vt[i] for i in range(3))
    theta0 = tuple(float(t) for t in scaled / norms)
    v = tuple(float(t) for t in vt[3] / norms)
    return Valley(theta0, v, float(sv[0] / sv[-2]), acc.n)


def fit_valley(vl: Valley, points: Sequence[tuple[float, float, float]]) -> float:
    """The RMS residual (m) of the slide's rows over ``points`` ((x, y, θ), SI) at the
    valley's best s for them: Y − Φ(θ0 + s v) is linear in s (inf for no points)."""
    if not points:
        return math.inf
    p = np.array(points, float)
    phi = np.column_stack((p[:, 0], np.ones(len(p)), -np.sin(p[:, 2]), -np.cos(p[:, 2])))
    r0 = p[:, 1] - phi @ np.array(vl.theta0)
    a = phi @ np.array(vl.v)
    aa = float(a @ a)
    s = float(a @ r0) / aa if aa > 0.0 else 0.0
    r = r0 - s * a
    return math.sqrt(float(r @ r) / len(p))


@dataclass(frozen=True)
class ValleyFit:
    """The insertion's window fitted on a valley: s and its std (from the fit's residual
    scatter), the hole corner's x (m), the R² (SS_tot centred), SS_res (m²), the
    column-scaled condition of [cos θ + M sin θ, ∂(w/2 + B sin θ)/∂s], and the values (SI:
    the slide's at s and the hole corner)."""

    s: float
    s_std: float
    alpha: float
    r2: float
    ss_res: float
    cond: float
    values: dict[str, float]


def fit_insertion(vl: Valley, points: Sequence[tuple[float, float, float]]) -> ValleyFit | None:
    """The 1-contact insertion over ``points`` ((x, y, θ), SI) with the hole corner on the
    table line and the peg on the valley ``vl`` (module docstring); None when the fit
    is singular."""
    if len(points) < 3:
        return None
    p = np.array(points, float)
    c, sn = np.cos(p[:, 2]), np.sin(p[:, 2])
    base = p[:, 0] * c + p[:, 1] * sn
    s, alpha, h = 0.0, 0.0, 1e-3
    a = np.empty((len(points), 2))
    tau = base
    for _ in range(_STEPS):
        v0, up, dn = vl.values(s), vl.values(s + h), vl.values(s - h)
        m = v0["table_slope"]
        dw = (up["peg_width"] - dn["peg_width"]) / (2.0 * h)
        db = (up["table_offset"] - dn["table_offset"]) / (2.0 * h)
        dm = (up["table_slope"] - dn["table_slope"]) / (2.0 * h)
        # τ' at s: base − w/2 − B sin θ = α (cos θ + M sin θ) + ds (w'/2 + B' sin θ + M'α sin θ)
        tau = base - 0.5 * v0["peg_width"] - v0["table_offset"] * sn
        a[:, 0] = c + m * sn
        a[:, 1] = 0.5 * dw + db * sn + dm * alpha * sn
        sol, *_ = np.linalg.lstsq(a, tau, rcond=None)
        if not np.all(np.isfinite(sol)):
            return None
        alpha, s = float(sol[0]), s + float(sol[1])
    vals = vl.values(s)
    m, b0, w = vals["table_slope"], vals["table_offset"], vals["peg_width"]
    tau = base - 0.5 * w - b0 * sn
    res = tau - alpha * (c + m * sn)
    ss_res = float(res @ res)
    tau_c = tau - tau.mean()
    ss_tot = float(tau_c @ tau_c)
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0.0 else math.nan
    norms = np.sqrt((a * a).sum(axis=0))
    if not float(norms.min()) > 0.0:
        return None
    cond = float(np.linalg.cond(a / norms))
    s_std = math.inf
    if len(points) > 2 and math.isfinite(cond):
        cov = np.linalg.pinv(a.T @ a) * (ss_res / (len(points) - 2))
        s_std = math.sqrt(max(float(cov[1, 1]), 0.0))
    vals["hole_corner_x"] = alpha
    vals["hole_corner_y"] = m * alpha + b0
    return ValleyFit(s, s_std, alpha, r2, ss_res, cond, vals)

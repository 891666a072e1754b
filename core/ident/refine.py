"""Joint refinement of all properties over all accepted samples of all subtasks (issue 5, 3).

The chained estimate (paper §III-A step 6) fits each subtask alone and substitutes its result
into the later ones; but w and L enter the corner and wall constraints too (docs/model.md table),
so those samples also inform them. Here every accepted sample of every contact subtask gives
one residual per active contact (docs/model.md constraints), and
``scipy.optimize.least_squares`` fits p = (M, B, w, L, α, β, ρ, D) to all of them at once:

- corner_on_table: perpendicular distance of c_left to y = Mx + B,
  (Y − (M X + B − a sin θ − b cos θ))/√(1+M²) (eq. 15, a = c_x + M c_y, b = c_y − M c_x);
- hole_corner_on_peg_side: X cos θ + Y sin θ − w/2 − (α cos θ + β sin θ) (eq. 16);
- peg_corner_on_right_wall: ρ_j(w, L, M) − ρ (eq. 17);
- peg_side_on_right_wall: the distance of the wall's top corner H_r (x + M y = ρ meets
  y = M x + B) from the peg's right side x_T = +w/2, (H_r − P)·(cos θ, sin θ) − w/2: zero
  flush on the wall and when pivoting on H_r (as core/regressors.py's model, which the
  segmenter tests this contact with);
- peg_corner_on_bottom: D_j(w, L, M, B) − D (the lowest corner's depth).

Each contact's residuals are weighted by 1/(σ_c √f_c): σ_c their RMS at the solution and
f_c = 1 + 2 Σ_k ρ_k their integrated autocorrelation time (50 Hz residuals are serially
correlated, so f_c samples carry about one sample's information). Residuals beyond
``trim_sigma`` times their RMS are dropped (samples a segmentation error gave to the wrong
contact) and the fit repeated (docs/tuning.md). Covariance = (JᵀJ)⁻¹ of the
weighted problem, plus a floor in quadrature (``std_floor`` per point coordinate: twice it for the
peg width, w = −2 c_x; propagated to the hole width). Hole width
W_h = (ρ − α − Mβ)/√(1+M²) with first-order propagation.

The fit starts from each contact alone (the slide's linear fit first). With ``start`` (the
segmenter's anchored values, ``Segmenter.refine_start``) it is also fitted from there and
the fit with the clearly higher robust likelihood is kept: on a slide rocked by 3°, the
linear start put w and L 21 mm off and the fit stayed there, its residuals weighted by their
own RMS (tests/core/test_second_opinion.py).

The accepted samples are chosen by core/ident/accepted.py (the one selector), over kept
states here (:func:`refine`) or by the stepped recorder (core/ident/refiner.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import savgol_filter

from propid.core.errors import ConfigError
from propid.core.ident.accepted import (
    N_VALUES,
    accepted_indices,
    contact_rows,
    data_end,
    select_accepted,
    state_arrays,
)
from propid.core.ident.friction import autocorr_inflation, table_friction
from propid.core.ident.jackknife import block_jackknife, widened
from propid.core.model.properties import PROPERTY_KEYS, Contact
from propid.core.model.regressors import hole_width, rho_j
from propid.core.model.task import TaskDecomposition, load_task
from propid.core.stream.sample import Sample

if TYPE_CHECKING:
    from propid.core.ident.identify import IdentifyResult

__all__ = [
    "PARAMS",
    "RefineConfig",
    "RefineResult",
    "accepted_indices",
    "data_end",
    "final_estimates",
    "fit_values",
    "force_variation",
    "lowest_corner_depth",
    "refine",
    "refine_data",
    "task_contacts",
]

_rho_j = cast(Callable[..., np.ndarray], rho_j)  # elementwise over numpy rows

#: Parameter vector order (property keys).
PARAMS: tuple[str, ...] = (
    "table_slope",
    "table_offset",
    "peg_width",
    "peg_length",
    "hole_corner_x",
    "hole_corner_y",
    "hole_right_wall",
    "hole_depth",
)
_SLOPE_LEVER = 0.05  # m: the std floor of the slope is std_floor over a slide's length
_TABLE = ("table_slope", "table_offset", "peg_width", "peg_length")
#: Parameters each contact's residual depends on.
_USES: dict[Contact, tuple[str, ...]] = {
    Contact.CORNER_ON_TABLE: _TABLE,
    Contact.HOLE_CORNER_ON_PEG_SIDE: ("peg_width", "hole_corner_x", "hole_corner_y"),
    Contact.PEG_CORNER_ON_RIGHT_WALL: ("peg_width", "peg_length", "table_slope", "hole_right_wall"),
    Contact.PEG_SIDE_ON_RIGHT_WALL: ("peg_width", "table_slope", "table_offset", "hole_right_wall"),
    Contact.PEG_CORNER_ON_BOTTOM: (*_TABLE, "hole_depth"),
}


#: Largest plausible arm compliance (m/N): a value above is surely in mm/N.
MAX_COMPLIANCE = 1.0e-2
#: Largest plausible angular compliance (rad/(N·m)).
MAX_ANGULAR_COMPLIANCE = 10.0
#: PHANToM-class priors (mean, std) of an uncalibrated arm: uniform on 0–0.5 mm/N, and on
#: 0–0.125 rad/(N·m) (the simulated arm's angular-to-linear ratio, 250 rad·m⁻¹).
COMPLIANCE_PRIOR = (0.25e-3, 0.5e-3 / math.sqrt(12.0))
ANGULAR_COMPLIANCE_PRIOR = (0.0625, 0.125 / math.sqrt(12.0))


@dataclass(frozen=True)
class RefineConfig:
    """The joint refinement's settings (SI).

    Parameters
    ----------
    trim_sigma, passes : drop residuals beyond ``trim_sigma`` σ_c and refit, ``passes``
        fits in all.
    min_samples : a contact with fewer accepted samples is left out.
    autocorr : weight each contact by its autocorrelation inflation f_c.
    window, boundary_guard : the segmenter's (samples).
    compliance : arm compliance c (m/N): the tip is at X − c·fx, Y − c·fy (the encoders lag
        the tip by the contact force over the arm stiffness; the controller output balances
        the contact force). None: unknown, estimated with ``compliance_prior``.
    compliance_std : std (m/N) of a given ``compliance``; 0 holds it fixed (a calibrated
        rig), > 0 makes it the prior of an estimated c.
    compliance_prior : (mean, std) (m/N) of an unknown c.
    angular_compliance, angular_compliance_std, angular_compliance_prior : the same for
        c_θ (rad/(N·m)): the tip angle is θ − c_θ·τ.
    std_floor : added in quadrature to every length std (m; the slope's over a 50 mm lever):
        the encoder count is a bias slow motion does not average out.
    max_samples : the stepped recorder's bound (core/ident/refiner.py; oldest dropped).
    jackknife_blocks : contiguous blocks per contact of the delete-a-block jackknife that
        widens the covariance where the trial's own variability exceeds the model's
        (core/ident/jackknife.py; < 2 off).
    force_smoothing : window (samples, odd; ≤ 2 off) of the Savitzky–Golay smoother
        (quadratic, ``scipy.signal.savgol_filter``) of the force channel where an
        estimated compliance deflects the pose and in the friction fit, over runs of
        consecutive samples (rows with t): the deflection follows the contact force,
        smooth at the push's 0.2–0.8 Hz, while the force estimate's broadband noise would
        bias c and μ low (errors in the regressor). A moving average of the same noise
        reduction (7 samples) attenuated the push itself by 2 % at 0.8 Hz and biased c
        high by as much; 15 samples of the quadratic smoother pass it to 0.1 %, with the
        noise variance 0.15 of the raw channel's.
    """

    trim_sigma: float = 3.0
    passes: int = 6
    min_samples: int = 10
    autocorr: bool = True
    window: int = 30
    boundary_guard: int | None = None
    compliance: float | None = None
    compliance_std: float = 0.0
    compliance_prior: tuple[float, float] = COMPLIANCE_PRIOR
    angular_compliance: float | None = None
    angular_compliance_std: float = 0.0
    angular_compliance_prior: tuple[float, float] = ANGULAR_COMPLIANCE_PRIOR
    std_floor: float = 1.0e-5
    max_samples: int = 360_000  # 2 h at 50 Hz (≈ 68 B/sample)
    force_smoothing: int = 15
    jackknife_blocks: int = 8

    def __post_init__(self) -> None:
        if not (isinstance(self.max_samples, int) and self.max_samples >= 1):
            raise ConfigError("refine.max_samples", "an integer ≥ 1 (samples)", self.max_samples)
        _check_compliance("compliance", "m/N", MAX_COMPLIANCE, self.compliance,
                          self.compliance_std, self.compliance_prior)  # fmt: skip
        _check_compliance("angular_compliance", "rad/(N·m)", MAX_ANGULAR_COMPLIANCE,
                          self.angular_compliance, self.angular_compliance_std,
                          self.angular_compliance_prior)  # fmt: skip
        if not (isinstance(self.force_smoothing, int) and self.force_smoothing >= 0):
            raise ConfigError("refine.force_smoothing", "an integer ≥ 0 (samples)",
                              self.force_smoothing)  # fmt: skip
        if not (isinstance(self.jackknife_blocks, int) and self.jackknife_blocks >= 0):
            raise ConfigError("refine.jackknife_blocks", "an integer ≥ 0 (< 2: off)",
                              self.jackknife_blocks)  # fmt: skip
        if not _nonneg(self.std_floor):
            raise ConfigError("refine.std_floor", "a finite number ≥ 0 (m)", self.std_floor)
        if not (self.trim_sigma > 1.0 and math.isfinite(self.trim_sigma)):
            raise ConfigError("refine.trim_sigma", "a number > 1 (σ)", self.trim_sigma)
        if not (isinstance(self.passes, int) and self.passes >= 1):
            raise ConfigError("refine.passes", "an integer ≥ 1", self.passes)
        if not (isinstance(self.min_samples, int) and self.min_samples >= 1):
            raise ConfigError("refine.min_samples", "an integer ≥ 1", self.min_samples)
        if not (isinstance(self.window, int) and self.window >= 1):
            raise ConfigError("refine.window", "an integer ≥ 1 (samples)", self.window)
        if self.boundary_guard is not None and not (
            isinstance(self.boundary_guard, int) and self.boundary_guard >= 0
        ):
            raise ConfigError(
                "refine.boundary_guard", "None or an integer ≥ 0", self.boundary_guard
            )

    def compliance_terms(self) -> tuple[dict[str, float], dict[str, tuple[float, float]]]:
        """(fixed values, priors (mean, std) of the estimated ones), keyed
        ``arm_compliance`` / ``arm_angular_compliance``."""
        fixed: dict[str, float] = {}
        priors: dict[str, tuple[float, float]] = {}
        for key, v, sd, prior in (
            ("arm_compliance", self.compliance, self.compliance_std, self.compliance_prior),
            ("arm_angular_compliance", self.angular_compliance, self.angular_compliance_std,
             self.angular_compliance_prior),
        ):  # fmt: skip
            if v is None:
                priors[key] = (float(prior[0]), float(prior[1]))
            elif sd > 0.0:
                priors[key] = (float(v), float(sd))
            else:
                fixed[key] = float(v)
        return fixed, priors


def _nonneg(v: object) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0


def _check_compliance(
    key: str, unit: str, limit: float, value: float | None, std: float, prior: object
) -> None:
    """ConfigError unless value (None or 0..limit), std (≥ 0) and prior ((mean, std > 0),
    mean 0..limit) are plausible; a value over ``limit`` is in the wrong unit."""
    hint = f"a finite number 0..{limit:g} ({unit}; a larger value is in the wrong unit)"
    if value is not None and not (_nonneg(value) and value <= limit):
        raise ConfigError(f"refine.{key}", hint, value)
    if not (_nonneg(std) and std <= limit):
        raise ConfigError(f"refine.{key}_std", hint, std)
    ok = (
        isinstance(prior, tuple)
        and len(prior) == 2
        and _nonneg(prior[0])
        and prior[0] <= limit
        and _nonneg(prior[1])
        and 0.0 < prior[1] <= limit
    )
    if not ok:
        raise ConfigError(f"refine.{key}_prior", f"(mean, std > 0), each ≤ {limit:g} {unit}", prior)


@dataclass
class RefineResult:
    """Refined ``estimates`` {KEY: {"value", "std", "n"}} (SI); ``counts`` accepted samples
    per contact used (after trimming); ``sigma`` per contact residual RMS (m);
    ``inflation`` f_c per contact; ``cost`` the final weighted cost; ``ok`` False when
    there was nothing to refine (then estimates is empty), with the reason in ``message``;
    ``n_samples`` good samples the recorder held and ``dropped`` the oldest it dropped
    (core/refiner.py; 0 from :func:`refine`); ``notes``: what the data could not tell
    (e.g. a missing or constant force channel: the compliance from its prior only)."""

    estimates: dict[str, dict[str, Any]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    sigma: dict[str, float] = field(default_factory=dict)
    inflation: dict[str, float] = field(default_factory=dict)
    cost: float = math.nan
    ok: bool = False
    message: str = ""
    n_samples: int = 0
    dropped: int = 0
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``{"estimates": {KEY: {"value", "std", "n"}}`` (SI) and the status
        fields ``ok``, ``message``, ``counts``, ``sigma`` (m), ``inflation``, ``cost`` (None
        when not finite), ``n_samples``, ``dropped``."""
        return {
            "estimates": {k: dict(v) for k, v in self.estimates.items()},
            "ok": self.ok,
            "message": self.message,
            "counts": dict(self.counts),
            "sigma": dict(self.sigma),
            "inflation": dict(self.inflation),
            "cost": self.cost if math.isfinite(self.cost) else None,
            "n_samples": self.n_samples,
            "dropped": self.dropped,
            "notes": list(self.notes),
        }


def final_estimates(
    chained: Mapping[str, Mapping[str, Any]], refined: RefineResult
) -> dict[str, dict[str, Any]]:
    """The estimates the live system publishes: per key, the refined entry where the
    refinement succeeded for it (``refined.ok`` and a finite value and std ≥ 0), else the
    chained one (``IdentifyResult.estimates`` / ``Estimates.to_dict()``), so a key the
    segmenter identified is never lost. Entries are ``{"value", "std", "n", "source"}``
    (SI; source ``"refined"`` or ``"chained"``) plus the chained entry's other fields
    (subtask, attempts); key order: PROPERTY_KEYS, then any others."""
    out: dict[str, dict[str, Any]] = {}
    ref = refined.estimates if refined.ok else {}
    keys = [k for k in PROPERTY_KEYS if k in chained or k in ref]
    keys += [k for k in (*chained, *ref) if k not in keys]
    for k in dict.fromkeys(keys):
        r = ref.get(k)
        base = dict(chained.get(k, {}))
        if r is not None and _finite_entry(r):
            base.update(value=float(r["value"]), std=float(r["std"]), n=int(r["n"]))
            base["source"] = "refined"
        elif k in chained:
            base["source"] = "chained"
        else:
            continue
        out[k] = base
    return out


def _finite_entry(e: Mapping[str, Any]) -> bool:
    v, s = e.get("value"), e.get("std")
    try:
        return math.isfinite(float(v)) and math.isfinite(float(s)) and float(s) >= 0.0  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return False


# ----------------------------------------------------------------------- residuals


def constraint_residuals(contact: Contact, p: Mapping[str, float], d: np.ndarray) -> np.ndarray:
    """Signed residuals (m) of one contact over data rows d = [x, y, c, s, θ]."""
    x, y, c, s = d[:, 0], d[:, 1], d[:, 2], d[:, 3]
    m, b0, w, length = p["table_slope"], p["table_offset"], p["peg_width"], p["peg_length"]
    if contact is Contact.CORNER_ON_TABLE:
        cx, cy = -0.5 * w, -length
        a, b = cx + m * cy, cy - m * cx
        return (y - (m * x + b0 - a * s - b * c)) / math.sqrt(1.0 + m * m)
    if contact is Contact.HOLE_CORNER_ON_PEG_SIDE:
        return x * c + y * s - 0.5 * w - (p["hole_corner_x"] * c + p["hole_corner_y"] * s)
    if contact is Contact.PEG_CORNER_ON_RIGHT_WALL:
        return _rho_j(x, y, c, s, w, length, m) - p["hole_right_wall"]
    if contact is Contact.PEG_SIDE_ON_RIGHT_WALL:
        hx = (p["hole_right_wall"] - m * b0) / (1.0 + m * m)
        hy = m * hx + b0
        return (hx - x) * c + (hy - y) * s - 0.5 * w
    if contact is Contact.PEG_CORNER_ON_BOTTOM:
        return lowest_corner_depth(x, y, c, s, w, length, m, b0) - p["hole_depth"]
    raise ValueError(contact)


def lowest_corner_depth(
    x: np.ndarray, y: np.ndarray, c: np.ndarray, s: np.ndarray,
    w: float, length: float, m: float, b0: float,
) -> np.ndarray:  # fmt: skip
    """D_j (m): depth below the table y = Mx + B of the deeper of the two peg corners
    c_left/right = (X ∓ w/2 cos θ + L sin θ, Y ∓ w/2 sin θ − L cos θ) (docs/model.md, bottom
    contact), elementwise over samples."""
    k = math.sqrt(1.0 + m * m)
    hw = 0.5 * w
    xl, yl = x - hw * c + length * s, y - hw * s - length * c
    xr, yr = x + hw * c + length * s, y + hw * s - length * c
    return np.maximum((m * xl + b0 - yl) / k, (m * xr + b0 - yr) / k)


def _init(data: Mapping[Contact, np.ndarray]) -> dict[str, float] | None:
    """Starting values from each contact alone (linear fits, medians), in task order."""
    t = data.get(Contact.CORNER_ON_TABLE)
    if t is None:
        return None
    phi = np.column_stack((t[:, 0], np.ones(len(t)), -t[:, 3], -t[:, 2]))
    (m, b0, a, b), *_ = np.linalg.lstsq(phi, t[:, 1], rcond=None)
    k = 1.0 + m * m
    p = {
        "table_slope": float(m),
        "table_offset": float(b0),
        "peg_width": float(-2.0 * (a - m * b) / k),
        "peg_length": float(-(b + m * a) / k),
    }
    h = data.get(Contact.HOLE_CORNER_ON_PEG_SIDE)
    if h is not None:
        rhs = h[:, 0] * h[:, 2] + h[:, 1] * h[:, 3] - 0.5 * p["peg_width"]
        (al, be), *_ = np.linalg.lstsq(h[:, 2:4], rhs, rcond=None)
        p["hole_corner_x"], p["hole_corner_y"] = float(al), float(be)
    if Contact.PEG_CORNER_ON_RIGHT_WALL in data:
        p["hole_right_wall"] = 0.0
        r = constraint_residuals(
            Contact.PEG_CORNER_ON_RIGHT_WALL, p, data[Contact.PEG_CORNER_ON_RIGHT_WALL]
        )
        p["hole_right_wall"] = float(np.median(r))
    elif Contact.PEG_SIDE_ON_RIGHT_WALL in data:
        # the side residual is r0 + ρ (cos θ + M sin θ)/(1 + M²): median of the zero crossings
        sd = data[Contact.PEG_SIDE_ON_RIGHT_WALL]
        p["hole_right_wall"] = 0.0
        r0 = constraint_residuals(Contact.PEG_SIDE_ON_RIGHT_WALL, p, sd)
        g = (sd[:, 2] + p["table_slope"] * sd[:, 3]) / (1.0 + p["table_slope"] ** 2)
        p["hole_right_wall"] = float(np.median(-r0 / g))
    if Contact.PEG_CORNER_ON_BOTTOM in data:
        p["hole_depth"] = 0.0
        p["hole_depth"] = float(
            np.median(
                constraint_residuals(
                    Contact.PEG_CORNER_ON_BOTTOM, p, data[Contact.PEG_CORNER_ON_BOTTOM]
                )
            )
        )
    return p


_COMPLIANCE_KEYS = ("arm_compliance", "arm_angular_compliance")
#: Smallest residual RMS σ_c (m) a contact is weighted by (exact data).
_SIGMA_MIN = 1e-10


def deflect(d: np.ndarray, cx: float, ct: float) -> np.ndarray:
    """Rows with the arm deflection removed: X − c·fx, Y − c·fy, θ − c_θ·τ (docs/model.md,
    sensing)."""
    out = d.copy()
    out[:, 0] -= cx * d[:, 5]
    out[:, 1] -= cx * d[:, 6]
    th = d[:, 4] - ct * d[:, 7]
    out[:, 2], out[:, 3], out[:, 4] = np.cos(th), np.sin(th), th
    return out


#: The force smoother's polynomial order, and the shortest run it smooths (samples).
_SMOOTH_ORDER = 2
_SMOOTH_MIN = 5


def smooth_forces(d: np.ndarray, width: int) -> np.ndarray:
    """Rows with fx, fy, τ (columns 5–7) smoothed by a quadratic Savitzky–Golay filter of
    ``width`` samples within each run of consecutive samples (column 8, t in s), its
    ends by the fitted polynomial; a run shorter than the window by its own longest odd
    window, one of fewer than 5 samples left as it is (rows without t are returned as
    they are). Exact for forces quadratic in time."""
    if width <= 2 or d.shape[1] < 9 or len(d) < 3:
        return d
    t = d[:, 8]
    dt = np.diff(t)
    step = float(np.median(dt))
    cuts = np.flatnonzero(~((dt > 0) & (dt < 1.5 * step))) + 1
    out = d.copy()
    for run in np.split(np.arange(len(d)), cuts):
        n = min(width | 1, run.size if run.size % 2 else run.size - 1)
        if n < _SMOOTH_MIN:
            continue
        out[run, 5:8] = savgol_filter(d[run, 5:8], n, _SMOOTH_ORDER, axis=0, mode="interp")
    return out


def _at(p: Mapping[str, float], d: np.ndarray) -> np.ndarray:
    """Rows at the parameters' compliance (estimated ones in p), else as given."""
    cx, ct = p.get("arm_compliance"), p.get("arm_angular_compliance")
    if cx is None and ct is None:
        return d
    return deflect(d, cx or 0.0, ct or 0.0)


def _prepare(
    data: Mapping[Contact, np.ndarray], cfg: RefineConfig
) -> tuple[dict[Contact, np.ndarray], dict[str, tuple[float, float]], list[str]]:
    """Rows with ≥ 8 columns (a missing force channel as zeros) and the fixed compliance
    removed; the priors of the estimated compliances; notes on the force channel."""
    fixed, priors = cfg.compliance_terms()
    notes: list[str] = []
    out: dict[Contact, np.ndarray] = {}
    missing = False
    for c, d0 in data.items():
        d = np.asarray(d0, float)
        if len(d) < cfg.min_samples:
            continue
        if d.shape[1] < 8:
            missing = True
            d = np.column_stack((d[:, :5], np.zeros((len(d), 3))))
        cx, ct = fixed.get("arm_compliance", 0.0), fixed.get("arm_angular_compliance", 0.0)
        d = deflect(d, cx, ct) if (cx != 0.0 or ct != 0.0) else d
        out[c] = smooth_forces(d, cfg.force_smoothing) if priors else d
    if priors and out:
        f = np.concatenate([d[:, 5:8] for d in out.values()])
        if missing:
            notes.append("force channel missing: arm compliance from its prior only")
        elif float(np.ptp(f[:, 0]) + np.ptp(f[:, 1])) < 1e-6:
            notes.append("force channel constant: arm compliance from its prior only")
        elif float(np.std(f[:, 0]) + np.std(f[:, 1])) < 0.05 * float(np.abs(f[:, :2]).mean()):
            notes.append("force varies < 5 %: arm compliance mostly from its prior")
    return out, priors, notes


def _start(
    data: dict[Contact, np.ndarray],
    priors: Mapping[str, tuple[float, float]],
    start: Mapping[str, float] | None = None,
) -> tuple[dict[Contact, np.ndarray], list[str], np.ndarray] | None:
    """(the contacts whose parameters can be started, the unknowns, their starting values:
    each contact alone at the priors' means, :func:`_init`, with ``start``'s values in
    place); None without table rows."""
    mean = {k: mu for k, (mu, _sd) in priors.items()}
    p0 = _init({c: _at(mean, d) for c, d in data.items()})
    if p0 is None:
        return None
    if start:
        p0.update((k, float(v)) for k, v in start.items() if k in p0)
    keys = [k for k in PARAMS if k in p0]
    data = {c: d for c, d in data.items() if set(_USES[c]) <= set(keys)}
    keys += list(priors)
    return data, keys, np.array([p0.get(k, mean.get(k, 0.0)) for k in keys])


def _fit(
    data: Mapping[Contact, np.ndarray],
    keys: list[str],
    x0: np.ndarray,
    priors: Mapping[str, tuple[float, float]],
    cfg: RefineConfig,
) -> tuple[Any, Any, dict[Contact, np.ndarray], dict[Contact, float], dict[str, float]]:
    """Trimmed, weighted joint fit: (solution, weighted residual function, kept rows, f_c,
    σ_c per contact). The priors enter as residuals (value − mean)/std."""
    scale = {c: 1.0 for c in data}
    keep = {c: np.ones(len(d), bool) for c, d in data.items()}
    infl = dict.fromkeys(data, 1.0)
    fun = _weighted(data, keys, priors, keep, scale)

    sol = None
    for _ in range(cfg.passes):
        # weights from the residuals at the current point, then trim, then fit
        p = dict(zip(keys, x0, strict=True))
        for c, d in data.items():
            r = constraint_residuals(c, p, _at(p, d))
            kept = r[keep[c]]
            sig = max(float(np.sqrt(np.mean(kept**2))) if kept.size else 0.0, _SIGMA_MIN)
            keep[c] = np.abs(r) <= cfg.trim_sigma * sig
            if keep[c].sum() < cfg.min_samples:
                keep[c] = np.ones(len(d), bool)
            infl[c] = autocorr_inflation(r[keep[c]]) if cfg.autocorr else 1.0
            scale[c] = sig * math.sqrt(infl[c])
        sol = least_squares(fun, x0, method="lm", x_scale="jac")
        x0 = sol.x
    assert sol is not None
    # final weights at the solution: σ_c = residual RMS there (χ²/dof ≈ 1 per contact)
    p = dict(zip(keys, sol.x, strict=True))
    sig_out = {}
    for c, d in data.items():
        r = constraint_residuals(c, p, _at(p, d[keep[c]]))
        s = max(float(np.sqrt(np.mean(r**2))), _SIGMA_MIN)
        sig_out[c.value] = s
        infl[c] = autocorr_inflation(r) if cfg.autocorr else 1.0
        scale[c] = s * math.sqrt(infl[c])
    return sol, fun, keep, infl, sig_out


def _weighted(
    data: Mapping[Contact, np.ndarray],
    keys: list[str],
    priors: Mapping[str, tuple[float, float]],
    keep: Mapping[Contact, np.ndarray],
    scale: Mapping[Contact, float],
) -> Callable[[np.ndarray], np.ndarray]:
    """The weighted residuals of the rows ``keep`` selects (read at each call), the priors
    as residuals (value − mean)/std."""
    prior_idx = [(keys.index(k), mu, sd) for k, (mu, sd) in priors.items()]

    def fun(xv: np.ndarray) -> np.ndarray:
        p = dict(zip(keys, xv, strict=True))
        parts = [constraint_residuals(c, p, _at(p, d[keep[c]])) / scale[c] for c, d in data.items()]
        if prior_idx:
            parts.append(np.array([(xv[i] - mu) / sd for i, mu, sd in prior_idx]))
        return np.concatenate(parts)

    return fun


# ----------------------------------------------------------------------- the fit


def refine_data(
    data: Mapping[Contact, np.ndarray],
    config: RefineConfig | None = None,
    start: Mapping[str, float] | None = None,
) -> RefineResult:
    """Joint fit over rows [x, y, cos θ, sin θ, θ(, fx, fy, τ(, t))] per contact (module
    docstring), the compliances RefineConfig leaves unknown among the unknowns, and the
    table's friction over the slide (core/ident/friction.py; needs t, s); the block
    jackknife widens the covariance (core/ident/jackknife.py).

    ``start``: values (SI) to fit from as well, besides each contact alone — the
    segmenter's anchored values (``Segmenter.refine_start``). The contacts-alone start
    begins at the slide's linear fit, which an uncalibrated arm's deflection can put
    20 mm off, and the fit can settle there: its residuals weighted by their own RMS make
    a poor fit look as good as the right one. The fit from ``start`` is kept when its
    robust likelihood is clearly higher (:func:`_robust_nll`)."""
    cfg = config or RefineConfig()
    data, priors, notes = _prepare(data, cfg)
    begun = _start(data, priors)
    if begun is None:
        return RefineResult(message="no accepted table-contact samples", notes=notes)
    data, keys, x0 = begun
    fitted = _fit(data, keys, x0, priors, cfg)
    if start:
        x1 = np.array([float(start.get(k, v)) for k, v in zip(keys, x0, strict=True)])
        other = _fit(data, keys, x1, priors, cfg)
        if _robust_nll(data, keys, other[0].x) < _robust_nll(data, keys, fitted[0].x) - _NLL_MARGIN:
            fitted = other
            notes = [*notes, "fitted from the segmenter's anchored values"]
    sol, fun, keep, infl, sig_out = fitted
    jac = _num_jac(fun, sol.x)
    try:
        cov = np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return RefineResult(message="singular normal matrix", notes=notes)
    if cfg.jackknife_blocks >= 2:
        scale = {c: sig_out[c.value] * math.sqrt(infl[c]) for c in data}
        jack = block_jackknife(
            lambda kp: _weighted(data, keys, priors, kp, scale), keep, sol.x,
            cfg.jackknife_blocks,
        )  # fmt: skip
        if jack is not None:
            cov = widened(cov, jack)
    n = {c.value: int(keep[c].sum()) for c in data}
    est = _estimates(keys, sol.x, cov, sum(n.values()), cfg)
    p = dict(zip(keys, sol.x, strict=True))
    table = data.get(Contact.CORNER_ON_TABLE)
    if table is not None:
        fr = table_friction(
            _at(p, table[keep[Contact.CORNER_ON_TABLE]]),
            p["table_slope"], p["peg_width"], p["peg_length"],
        )  # fmt: skip
        if fr is not None:
            est["table_friction"] = {"value": fr.mu, "std": fr.std, "n": fr.n}
    return RefineResult(
        est, n, sig_out, {c.value: float(f) for c, f in infl.items()}, float(sol.cost), True,
        notes=notes,
    )  # fmt: skip


#: How much lower (in units of −2 log L) a fit's robust likelihood must be to replace the
#: contacts-alone one (:func:`refine_data`): the same minimum reached from two starts differs
#: by far less, a wrong one by hundreds.
_NLL_MARGIN = 10.0


def _robust_nll(data: Mapping[Contact, np.ndarray], keys: list[str], x: np.ndarray) -> float:
    """−2 log-likelihood up to a constant of the residuals at ``x``, each contact with its
    own variance, robustly: Σ_c n_c log s_c², s_c the residuals' median absolute value
    (every row counts, none trimmed: comparable between solutions)."""
    p = dict(zip(keys, x, strict=True))
    out = 0.0
    for c, d in data.items():
        r = constraint_residuals(c, p, _at(p, d))
        s = max(float(np.median(np.abs(r))), _SIGMA_MIN)
        out += r.size * math.log(s * s)
    return out


#: LM fits (weights and trimming redone between, each from the last) of :func:`fit_values`:
#: four reach exact data's values to 1e-9, a slide's alone included (three leave 3 nm
#: there); the published refinement uses ``RefineConfig.passes``.
_VALUE_PASSES = 4


def fit_values(
    data: Mapping[Contact, np.ndarray],
    config: RefineConfig | None = None,
    start: Mapping[str, float] | None = None,
) -> dict[str, float] | None:
    """The joint fit's values alone (SI; the estimated compliances among them): ``refine_data``
    without covariance, jackknife or friction and with at most four passes, ~5–25 ms for a
    15 s trial (core/ident/anchor.py substitutes them in later subtasks' tests), started
    from ``start`` where it has a value (SI; the segmenter's chained or joint values: the
    seat's lowest-corner rows led a start from each contact alone astray); None when there
    are no table-contact rows."""
    cfg = config or RefineConfig()
    data, priors, _notes = _prepare(data, cfg)
    begun = _start(data, priors, start)
    if begun is None:
        return None
    data, keys, x0 = begun
    lean = replace(cfg, passes=min(cfg.passes, _VALUE_PASSES))
    sol = _fit(data, keys, x0, priors, lean)[0]
    if not np.all(np.isfinite(sol.x)):
        return None
    return {k: float(v) for k, v in zip(keys, sol.x, strict=True)}


def force_variation(forces: Iterable[tuple[np.ndarray, np.ndarray]]) -> float:
    """The largest relative spread of the contact-force magnitude |(fx, fy)| within one
    group of samples (a contact's rows, a subtask's accepted samples; 0 without any): its
    interquartile range over 1.349 times its median (σ/μ for Gaussian scatter), so a few
    samples of a contact's onset or lift-off do not count as a varying push. A varying
    force is what makes the arm's compliance observable: a constant deflection c·F is
    absorbed into the geometry's offsets."""
    out = 0.0
    for fx, fy in forces:
        n = len(fx)
        if n < 4:
            continue
        ks = (n // 4, n // 2, (3 * n) // 4)  # order statistics: O(n), no full sort
        q1, q2, q3 = (float(v) for v in np.partition(np.hypot(fx, fy), ks)[list(ks)])
        if q2 > 0.0 and math.isfinite(q2):
            out = max(out, (q3 - q1) / (1.349 * q2))
    return out


def _estimates(
    keys: list[str], x: np.ndarray, cov: np.ndarray, n: int, cfg: RefineConfig
) -> dict[str, dict[str, Any]]:
    """Entries {value, std, n} per parameter, and the hole width W_h = (ρ − α − Mβ)/√(1+M²)
    with first-order propagation."""
    est: dict[str, dict[str, Any]] = {}
    floors = np.array([_floor(k, cfg.std_floor) for k in keys])
    for i, k in enumerate(keys):
        est[k] = {"value": float(x[i]), "std": math.sqrt(max(cov[i, i], 0.0) + floors[i] ** 2),
                  "n": n}  # fmt: skip
    if {"hole_right_wall", "hole_corner_x", "hole_corner_y"} <= set(keys):
        idx = [keys.index(k) for k in ("hole_right_wall", "hole_corner_x", "hole_corner_y",
                                       "table_slope")]  # fmt: skip
        v = np.array([x[i] for i in idx])
        g = np.zeros(len(keys))
        for j, i in enumerate(idx):
            h = 1e-7
            vp, vm = v.copy(), v.copy()
            vp[j] += h
            vm[j] -= h
            g[i] = (hole_width(*vp) - hole_width(*vm)) / (2 * h)
        var = float(g @ cov @ g) + float(g**2 @ floors**2)  # each parameter's floor, propagated
        est["hole_width"] = {"value": float(hole_width(*v)), "std": math.sqrt(max(var, 0.0)),
                             "n": n}  # fmt: skip
    return est


#: The encoder-count floor of a parameter in units of ``std_floor`` (a point coordinate's):
#: the peg width is twice its corner's x in the tool frame (w = −2 c_x, docs/model.md).
_FLOOR_GAIN = {"peg_width": 2.0}


def _floor(key: str, std_floor: float) -> float:
    """The std floor (SI) of one refined parameter: ``std_floor`` per point coordinate (m),
    over a slide's length for the slope, none for the compliances."""
    if key in _COMPLIANCE_KEYS:
        return 0.0
    if key == "table_slope":
        return std_floor / _SLOPE_LEVER
    return std_floor * _FLOOR_GAIN.get(key, 1.0)


def _num_jac(fun: Any, x: np.ndarray) -> np.ndarray:
    f0 = fun(x)
    jac = np.empty((f0.size, x.size))
    for i in range(x.size):
        h = 1e-7 * max(abs(float(x[i])), 1e-2)
        xp, xm = x.copy(), x.copy()
        xp[i] += h
        xm[i] -= h
        jac[:, i] = (fun(xp) - fun(xm)) / (2 * h)
    return jac


def refine(
    samples: Sequence[Sample],
    result: IdentifyResult,
    task: TaskDecomposition | None = None,
    config: RefineConfig | None = None,
) -> RefineResult:
    """Refine an ``identify(samples, keep_states=True)`` result over the same samples (the
    samples core/ident/accepted.py selects, as the stepped Refiner does). A sample the
    outlier check dropped (core/ident/outliers.py) has a state — it was held a sample — so
    it can be selected here, where the segmenter's own recorder (``identify(...,
    refine=...)``, the live service) never holds it; the fit's trim removes a gross one."""
    cfg = config or RefineConfig()
    states = result.states
    if states is None or len(states) != len(samples):
        raise ConfigError("refine.result", "identify(..., keep_states=True) on these samples",
                          None if states is None else len(states))  # fmt: skip
    task = task if task is not None else load_task(None)
    guard = cfg.window // 2 if cfg.boundary_guard is None else cfg.boundary_guard
    good, stamps, meta = state_arrays(states)
    values = np.array(
        [(float(s.x), float(s.y), float(s.theta), float(s.fx), float(s.fy), float(s.torque))
         for s in (samples[i] for i in good)],
        dtype=float,
    ).reshape(-1, N_VALUES)  # fmt: skip
    marks = select_accepted(stamps, meta, result.intervals, cfg.window, guard)
    return refine_data(contact_rows(values, stamps, marks, task_contacts(task)), cfg)


def task_contacts(task: TaskDecomposition) -> dict[int, tuple[Contact, ...]]:
    """Subtask index → its active contacts."""
    return {sp.index: tuple(sp.contacts) for sp in task.subtasks}

"""The compliance a simulated trial's poses contain, from its ground truth (bench use).

On the dynamic simulator the measured pose is displaced by the arm's deflection
(core/sim/world.py) *and* by the penalty contacts' own give (core/sim/contact.py: each
contact penetrates by F_n/k along its normal). Along a single contact's normal the two add
(arm + 1/k, in series); where two contacts share the load their give is not a deflection
along the force estimate at all, and the best (c, c_θ) over the whole trial is not the arm's.
So the arm's configured compliance is not what any pose-based estimate can recover there.
``data_compliance`` measures what can: the (c, c_θ) that best put the measured poses on the
*true* geometry's constraints (docs/model.md 'Sensing': X − c·fx, Y − c·fy, θ − c_θ·τ), over
the samples the simulator labels with each contact, with the forces smoothed as the joint
refinement smooths them. It knows the geometry and the labels exactly, so it is a reference
for the estimator, not an estimator.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from scipy.optimize import least_squares

from propid.core.ident.refine import constraint_residuals, deflect, smooth_forces
from propid.core.model.properties import Contact
from propid.core.stream.raw import CONTACT_BITS

#: Fewest labelled samples a contact needs to enter the fit.
MIN_ROWS = 10


def data_compliance(
    rows: np.ndarray,
    contacts: np.ndarray,
    geometry: Mapping[str, float],
    start: tuple[float, float] = (0.0, 0.0),
    smoothing: int = 15,
) -> tuple[float, float] | None:
    """(c m/N, c_θ rad/(N·m)) of least squares constraint residual over labelled samples.

    Parameters
    ----------
    rows : samples [x, y, cos θ, sin θ, θ, fx, fy, τ, t] (SI, t in s), in time order.
    contacts : each row's true contact bit mask (CONTACT_BITS).
    geometry : the true properties (docs/model.md names, m).
    start : the fit's starting point (the arm's configured compliance).
    smoothing : the force smoother's window (core/ident/refine.py ``smooth_forces``).

    Returns None when no contact has ``MIN_ROWS`` labelled samples.
    """
    d = smooth_forces(np.asarray(rows, float), smoothing)
    mask = np.asarray(contacts, int)
    groups: dict[Contact, np.ndarray] = {}
    for contact, bit in CONTACT_BITS.items():
        sel = (mask & bit) != 0
        if int(sel.sum()) >= MIN_ROWS:
            groups[contact] = d[sel]
    if not groups:
        return None

    def fun(x: np.ndarray) -> np.ndarray:
        return np.concatenate(
            [constraint_residuals(c, geometry, deflect(g, x[0], x[1])) for c, g in groups.items()]
        )

    sol = least_squares(fun, np.asarray(start, float), x_scale=np.array([1e-4, 1e-2]))
    return float(sol.x[0]), float(sol.x[1])

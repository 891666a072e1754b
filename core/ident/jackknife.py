"""The joint refinement's error bars from the trial itself: a delete-a-block jackknife.

The model covariance (JᵀJ)⁻¹ of core/ident/refine.py holds when each contact's residuals
are the sensor noise about the right model. Errors that change over the trial — the angle
encoder's count bias at the angles a contact happened to be held at, friction along the
peg's side, a push the compliance model follows imperfectly — are neither: they move the
parameters by more than the noise does, and the error bars were found to cover the truth in
86 % of trials against the 95 % a 2σ bar claims (bench/accuracy.py, seed 2027). The
jackknife measures that spread directly: each contact's kept rows are cut into ``blocks``
contiguous blocks in time order; replicate g refits without block g of every contact (from
the solution, the same weights); the covariance is (G − 1)/G Σ_g (x_g − x̄)(x_g − x̄)ᵀ
(Künsch's block jackknife for serially dependent data). ``widened`` keeps the model's
correlations and scales each parameter's std up to the jackknife's where that is larger.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import TypeVar

import numpy as np
from scipy.optimize import least_squares

K = TypeVar("K")


def block_jackknife(
    make_fun: Callable[[Mapping[K, np.ndarray]], Callable[[np.ndarray], np.ndarray]],
    keep: Mapping[K, np.ndarray],
    x: np.ndarray,
    blocks: int,
) -> np.ndarray | None:
    """The delete-a-block jackknife covariance of the fit's parameters (module docstring).

    Parameters
    ----------
    make_fun
        Builds the weighted residual function of the rows a keep-mask per contact selects.
    keep
        The rows the fit kept, per contact (boolean masks in time order).
    x
        The fit's solution (each replicate starts there).
    blocks
        Blocks per contact (≥ 2).

    Returns
    -------
    The covariance, or None when a replicate fails or a contact has fewer rows than blocks.
    """
    rows = {c: np.flatnonzero(k) for c, k in keep.items()}
    if blocks < 2 or any(len(r) < blocks for r in rows.values()):
        return None
    reps = []
    for g in range(blocks):
        masks = {}
        for c, r in rows.items():
            m = np.array(keep[c], dtype=bool)
            m[r[g * len(r) // blocks : (g + 1) * len(r) // blocks]] = False
            masks[c] = m
        sol = least_squares(make_fun(masks), x, method="lm", x_scale="jac")
        if not (sol.success and np.all(np.isfinite(sol.x))):
            return None
        reps.append(sol.x)
    d = np.array(reps) - np.mean(reps, axis=0)
    return (blocks - 1) / blocks * (d.T @ d)


def widened(cov: np.ndarray, jack: np.ndarray) -> np.ndarray:
    """``cov`` with each parameter's std raised to the jackknife's where that is larger,
    the correlations kept (D cov D, D = diag(max(1, √(jack_ii / cov_ii))): positive
    semi-definite as ``cov`` is)."""
    var, jvar = np.diag(cov), np.diag(jack)
    ratio = np.where(var > 0.0, jvar / np.where(var > 0.0, var, 1.0), 1.0)
    d = np.sqrt(np.maximum(ratio, 1.0))
    return cov * np.outer(d, d)

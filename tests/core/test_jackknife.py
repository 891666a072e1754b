"""The refinement's block jackknife (core/ident/jackknife.py): exact data have no spread, a
drifting error that white-noise error bars miss widens them, and widening keeps the model's
correlations."""

from __future__ import annotations

import numpy as np

from propid.core.ident.jackknife import block_jackknife, widened


def _line(t: np.ndarray, y: np.ndarray):
    """A straight-line fit's residual function per keep-mask (one 'contact')."""

    def make(keep):
        m = keep["c"]

        def fun(x: np.ndarray) -> np.ndarray:
            return (x[0] + x[1] * t[m]) - y[m]

        return fun

    return make


def test_exact_data_have_no_spread() -> None:
    t = np.linspace(0.0, 1.0, 200)
    y = 0.3 + 2.0 * t
    jack = block_jackknife(_line(t, y), {"c": np.ones(t.size, bool)}, np.array([0.3, 2.0]), 8)
    assert jack is not None and np.all(np.abs(jack) < 1e-20)


def test_a_drifting_error_widens_what_the_noise_model_gives() -> None:
    rng = np.random.default_rng(1)
    t = np.linspace(0.0, 1.0, 400)
    noise = 1e-3 * rng.standard_normal(t.size)
    drift = 2e-2 * np.sin(2 * np.pi * 1.5 * t)  # slow, not white: the model's σ misses it
    y = 0.3 + 2.0 * t + noise + drift
    a = np.column_stack((np.ones_like(t), t))
    x, *_ = np.linalg.lstsq(a, y, rcond=None)
    r = y - a @ x
    cov = np.linalg.inv(a.T @ a) * float(r @ r) / (t.size - 2)
    jack = block_jackknife(_line(t, y), {"c": np.ones(t.size, bool)}, x, 8)
    assert jack is not None
    assert jack[1, 1] > 2.0 * cov[1, 1]
    w = widened(cov, jack)
    assert np.allclose(np.diag(w), np.maximum(np.diag(cov), np.diag(jack)))
    corr = cov[0, 1] / np.sqrt(cov[0, 0] * cov[1, 1])
    assert np.isclose(w[0, 1] / np.sqrt(w[0, 0] * w[1, 1]), corr)
    assert np.all(np.linalg.eigvalsh(w) >= 0.0)


def test_too_few_rows_for_the_blocks_gives_nothing() -> None:
    t = np.linspace(0.0, 1.0, 5)
    assert block_jackknife(_line(t, t), {"c": np.ones(5, bool)}, np.zeros(2), 8) is None

"""Windowed RLS (``propid.core.ident.window_ls``) against re-solving every window with lstsq.

Same windows, same answers: realistic slide-regression data (docs/model.md ``corner_on_table``,
rows [X, 1, −sin θ, −cos θ], τ = Y, reference geometry, PHANToM-class noise), p = 4, n = 30.
The baseline is the paper's computation: ``numpy.linalg.lstsq`` on each window plus R² and σ
from its residual. Both loops are timed alternately (best of ``repeats``) in one run, then
the answers are compared over every window. Relative θ difference: max |Δθ_i| / max |θ_i|.

    python bench/rls_speed.py        # prints rls_vs_batch_speedup: X, costs, differences
"""

from __future__ import annotations

import math
import time

import numpy as np

from propid.core.ident.window_ls import WindowedLS

#: Reference geometry (docs/model.md): M = 0, B = −80 mm, w = 12.7 mm, L = 52.5 mm.
_M, _B, _W, _L = 0.0, -0.080, 0.0127, 0.0525


def slide_data(steps: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Φ (steps × 4) and τ for the slide subtask at 50 Hz, ``c_left`` on the table.

    X slides back and forth over 30 mm (period 6 s), θ rocks 0.6 ± 0.08 rad (period 1.7 s),
    measured X, Y quantised to 0.03 mm plus 0.05 mm white noise, θ plus 1 mrad.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(steps) / 50.0
    x = 0.015 + 0.015 * np.sin(2 * np.pi * t / 6.0)
    th = 0.6 + 0.08 * np.sin(2 * np.pi * t / 1.7 + 0.3)
    cx, cy = -_W / 2, -_L
    a, b = cx + _M * cy, cy - _M * cx
    y = _M * x + _B - a * np.sin(th) - b * np.cos(th)  # docs/model.md corner_on_table row
    q = 3e-5
    xm = np.round(x / q) * q + rng.normal(0.0, 5e-5, steps)
    ym = np.round(y / q) * q + rng.normal(0.0, 5e-5, steps)
    thm = th + rng.normal(0.0, 1e-3, steps)
    phi = np.column_stack([xm, np.ones(steps), -np.sin(thm), -np.cos(thm)])
    return phi, ym


def _batch(phi: np.ndarray, tau: np.ndarray, n: int, lo: int, hi: int) -> list:
    """lstsq + R² + σ for the windows ending at samples lo..hi−1 (the paper's computation)."""
    out = []
    p = phi.shape[1]
    lstsq = np.linalg.lstsq
    for i in range(lo + 1, hi + 1):
        a = phi[i - n : i]
        y = tau[i - n : i]
        theta = lstsq(a, y, rcond=None)[0]
        r = y - a @ theta
        ss_res = float(r @ r)
        d = y - y.mean()
        r2 = 1.0 - ss_res / float(d @ d)
        out.append((theta, r2, math.sqrt(ss_res / (n - p))))
    return out


def measure(
    steps: int = 20000, window: int = 30, repeats: int = 3, chunk: int = 500, seed: int = 0
) -> dict:
    """Per-step cost of both methods (µs), speedup, and max differences of the answers.

    The stream is timed in chunks, each chunk by both methods back to back, keeping the
    fastest of ``repeats`` passes per chunk and method, so that load from other processes
    on the machine falls on both alike.
    """
    phi, tau = slide_data(steps + window - 1, seed)
    rows = phi.tolist()
    taus = tau.tolist()
    total = len(taus)
    bounds = list(range(window - 1, total, chunk)) + [total]
    best_rls = [math.inf] * (len(bounds) - 1)
    best_batch = [math.inf] * (len(bounds) - 1)
    fits: list = []
    ref: list = []
    clock = time.perf_counter
    for _ in range(repeats):
        wls = WindowedLS(phi.shape[1], window)
        update = wls.update
        for r, t in zip(rows[: window - 1], taus[: window - 1], strict=True):
            update(r, t)
        fits, ref = [], []
        for k, (lo, hi) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
            t0 = clock()
            got = [update(r, t) for r, t in zip(rows[lo:hi], taus[lo:hi], strict=True)]
            t1 = clock()
            want = _batch(phi, tau, window, lo, hi)
            t2 = clock()
            best_rls[k] = min(best_rls[k], t1 - t0)
            best_batch[k] = min(best_batch[k], t2 - t1)
            fits += got
            ref += want
    t_rls, t_batch = sum(best_rls), sum(best_batch)
    d_theta = d_r2 = d_sigma = 0.0
    for f, (theta, r2, sigma) in zip(fits, ref, strict=True):
        scale = float(np.max(np.abs(theta)))
        d_theta = max(d_theta, float(np.max(np.abs(np.asarray(f.theta) - theta))) / scale)
        d_r2 = max(d_r2, abs(f.r2 - r2))
        d_sigma = max(d_sigma, abs(f.sigma - sigma) / sigma)
    return {
        "steps": len(fits),
        "window": window,
        "n_params": phi.shape[1],
        "rls_us_per_step": 1e6 * t_rls / len(fits),
        "batch_us_per_step": 1e6 * t_batch / len(fits),
        "rls_vs_batch_speedup": t_batch / t_rls,
        "max_rel_diff_theta": d_theta,
        "max_abs_diff_r2": d_r2,
        "max_rel_diff_sigma": d_sigma,
        "min_r2": min(f.r2 for f in fits),
    }


def main() -> None:
    res = measure()
    print(f"rls_vs_batch_speedup: {res['rls_vs_batch_speedup']:.2f}")
    print(f"rls_us_per_step: {res['rls_us_per_step']:.2f}")
    print(f"batch_us_per_step: {res['batch_us_per_step']:.2f}")
    print(f"max_rel_diff_theta: {res['max_rel_diff_theta']:.3e}")
    print(f"max_abs_diff_r2: {res['max_abs_diff_r2']:.3e}")
    print(f"max_rel_diff_sigma: {res['max_rel_diff_sigma']:.3e}")
    print(f"min_r2: {res['min_r2']:.4f}")
    print(f"steps: {res['steps']}  window: {res['window']}  n_params: {res['n_params']}")


if __name__ == "__main__":
    main()

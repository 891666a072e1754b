"""The combined estimator is exactly batch least squares; substitution and pooling."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from propid.core.ident.estimator import LSAccumulator, combine, pool
from propid.core.model.properties import Contact
from propid.core.model.task import load_task


def _fill(acc: LSAccumulator, a: np.ndarray, y: np.ndarray, d: np.ndarray | None = None) -> None:
    for i in range(a.shape[0]):
        acc.add(a[i].tolist(), float(y[i]), () if d is None else d[i].tolist())


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    n=st.integers(6, 300),
    p=st.integers(1, 4),
    noise=st.sampled_from([0.0, 1e-6, 1e-3]),
)
def test_equals_batch_lstsq(seed: int, n: int, p: int, noise: float) -> None:
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n, p))
    if p >= 2:
        a[:, 1] = 1.0
    y = a @ rng.normal(size=p) + noise * rng.normal(size=n)
    acc = LSAccumulator(p)
    _fill(acc, a, y)
    theta, cov, _ = acc.solve()
    ref, *_ = np.linalg.lstsq(a, y, rcond=None)
    scale = max(1.0, float(np.abs(ref).max()))
    assert np.abs(theta - ref).max() <= 1e-9 * scale
    res = y - a @ ref
    assert acc.rss == pytest.approx(float(res @ res), rel=1e-7, abs=1e-24)
    ref_cov = float(res @ res) / (n - p) * np.linalg.inv(a.T @ a)
    assert np.allclose(cov, ref_cov, rtol=1e-6, atol=1e-25)
    assert acc.theta() == pytest.approx(tuple(theta), rel=1e-9, abs=1e-12)


def test_ill_conditioned_slide_rows_stay_exact() -> None:
    """Rows [X, 1, −sin θ, −cos θ] with θ ≈ 0.6 ± 0.08: square-root form keeps 1e-9."""
    rng = np.random.default_rng(5)
    n = 5000
    th = 0.6 + 0.08 * np.sin(np.linspace(0, 40, n))
    x = np.linspace(-0.06, 0.0, n)
    a = np.c_[x, np.ones(n), -np.sin(th), -np.cos(th)]
    truth = np.array([0.02, -0.08, -0.007, -0.052])
    y = a @ truth + 1e-5 * rng.normal(size=n)
    acc = LSAccumulator(4)
    _fill(acc, a, y)
    ref, *_ = np.linalg.lstsq(a, y, rcond=None)
    assert np.abs(acc.solve()[0] - ref).max() <= 1e-9 * np.abs(ref).max()


def test_merged_and_q_shift_are_exact_for_linear_tau() -> None:
    """τ = y − q/2 (as hole_corner_on_peg_side): moving to another q is exact."""
    rng = np.random.default_rng(2)
    a = np.c_[np.cos(np.linspace(0.3, 0.9, 80)), np.sin(np.linspace(0.3, 0.9, 80))]
    y = a @ [0.053, -0.08] + 1e-6 * rng.normal(size=80)
    w0, w1 = 0.0127, 0.0131
    d = np.full((80, 1), -0.5)
    acc1, acc2 = LSAccumulator(2, (w0,)), LSAccumulator(2, (w0,))
    _fill(acc1, a[:40], y[:40] - w0 / 2, d[:40])
    _fill(acc2, a[40:], y[40:] - w0 / 2, d[40:])
    both = acc1.merged([acc2], (w1,))
    ref, *_ = np.linalg.lstsq(a, y - w1 / 2, rcond=None)
    assert np.abs(both.solve((w1,))[0] - ref).max() < 1e-12
    assert both.n == 80
    _, _, dq = both.solve((w1,))
    ref_dq, *_ = np.linalg.lstsq(a, -0.5 * np.ones(80), rcond=None)
    assert np.allclose(dq[:, 0], ref_dq)


def test_filterpy_constant_state_kalman_is_the_same_estimate() -> None:
    """The issue's suggestion: a constant-state Kalman filter (RLS) with a vague prior
    converges to the same least squares estimate; ours is that limit, exactly."""
    from filterpy.kalman import KalmanFilter

    rng = np.random.default_rng(9)
    n = 400
    a = np.c_[rng.uniform(-0.06, 0, n), np.ones(n)]
    y = a @ [0.03, -0.08] + 1e-4 * rng.normal(size=n)
    kf = KalmanFilter(dim_x=2, dim_z=1)
    kf.F = np.eye(2)
    kf.Q = np.zeros((2, 2))
    kf.R = np.array([[1e-8]])
    kf.P = np.eye(2) * 1e6
    kf.x = np.zeros((2, 1))
    acc = LSAccumulator(2)
    for i in range(n):
        kf.H = a[i : i + 1]
        kf.predict()
        kf.update(np.array([[y[i]]]))
        acc.add(a[i].tolist(), float(y[i]))
    assert np.allclose(kf.x[:, 0], acc.solve()[0], rtol=0, atol=1e-7)


def test_pool_merges_consistent_and_drops_inconsistent_attempts() -> None:
    rng = np.random.default_rng(4)

    def attempt(offset: float) -> LSAccumulator:
        a = np.c_[rng.uniform(-0.05, 0.05, 60), np.ones(60)]
        y = a @ [0.01, offset] + 1e-5 * rng.normal(size=60)
        acc = LSAccumulator(2)
        _fill(acc, a, y)
        return acc

    a1, a2, a3 = attempt(-0.08), attempt(-0.08), attempt(-0.075)
    pooled, used, dropped = pool([a1, a2], (), 1e-3)
    assert (used, dropped, pooled.n) == (2, 0, 120)
    pooled, used, dropped = pool([a1, a2, a3], (), 1e-3)  # the latest (moved) wins
    assert (used, dropped) == (1, 2)
    assert pooled.solve()[0][1] == pytest.approx(-0.075, abs=1e-5)


def test_combine_substitutes_and_propagates_uncertainty() -> None:
    """Slide then insert_one rows built exactly from the reference geometry."""
    from propid.core.model.regressors import MODELS
    from propid.core.sim.kinematic import KinematicConfig, kinematic_trial

    task = load_task(None)
    tr = kinematic_trial(KinematicConfig(noise=True, seed=3))
    g = tr.geometry.as_properties()
    accs = {}
    for lab, contact in ((2, Contact.CORNER_ON_TABLE), (3, Contact.HOLE_CORNER_ON_PEG_SIDE)):
        m = MODELS[contact]
        q = tuple(g[k] + 1e-4 for k in m.needs)  # rows built with a slightly wrong w
        acc = LSAccumulator(m.n_params, q)
        for s, lb in zip(tr.samples, tr.subtask, strict=True):
            if lb != lab:
                continue
            c, sn = np.cos(s.theta), np.sin(s.theta)
            phi, tau = m.row(s.x, s.y, float(c), float(sn), s.theta, q)
            acc.add(phi, tau, m.dtau(s.x, s.y, float(c), float(sn), s.theta, q))
        accs[(lab, contact)] = [acc]
    est = combine(task, accs)
    keys = set(est.properties)
    assert keys == {"table_slope", "table_offset", "peg_width", "peg_length", "hole_corner_x",
                    "hole_corner_y"}  # fmt: skip
    for k, e in est.properties.items():
        assert abs(e.value - g[k]) < 4 * e.std, (k, e)
    # α's std includes w's (substituted) uncertainty: larger than its own regression's
    own = accs[(3, Contact.HOLE_CORNER_ON_PEG_SIDE)][0].solve((est.properties["peg_width"].value,))[
        1
    ]
    assert est.properties["hole_corner_x"].std > np.sqrt(own[0, 0])


def test_unexcited_latest_attempt_never_decides() -> None:
    """A straight slide (θ almost constant: sin θ, cos θ collinear with the intercept) as the
    latest attempt: the earlier excited attempt is the reference; the straight one is merged
    only when consistent, and never used alone (pool and combined_values)."""
    from propid.core.ident.estimator import combined_values
    from propid.core.model.regressors import MODELS

    rng = np.random.default_rng(7)
    m, b, a_, b_ = 0.02, -0.08, 0.006, -0.05

    def attempt(th_amp: float, n: int, bias: float = 0.0) -> LSAccumulator:
        x = rng.uniform(-0.03, 0.0, n)
        th = 0.6 + th_amp * np.sin(np.linspace(0, 6, n)) + 1e-4 * rng.normal(size=n)
        phi = np.c_[x, np.ones(n), -np.sin(th), -np.cos(th)]
        y = phi @ [m, b + bias, a_, b_] + 2e-5 * rng.normal(size=n)
        acc = LSAccumulator(4)
        _fill(acc, phi, y)
        return acc

    rocked, straight = attempt(0.09, 150), attempt(0.0, 40)
    assert rocked.cond() < 1e4 < straight.cond()
    assert rocked.excited(1e4) and not straight.excited(1e4)
    pooled, used, dropped = pool([rocked, straight], (), 1e-3, max_cond=1e4)
    assert pooled is not None and (used, dropped) == (2, 0)
    theta, cov, _ = pooled.solve()
    assert np.all(np.abs(theta - [m, b, a_, b_]) <= 4 * np.sqrt(np.diag(cov)))
    # inconsistent straight slide (off by 2 mm): dropped, the rocked attempt stands
    off = attempt(0.0, 40, bias=0.002)
    pooled, used, dropped = pool([rocked, off], (), 1e-3, max_cond=1e4)
    assert (used, dropped) == (1, 1)
    assert np.allclose(pooled.solve()[0], rocked.solve()[0], rtol=0, atol=0)
    # only unexcited attempts: not identified
    assert pool([straight], (), 1e-3, max_cond=1e4) == (None, 0, 0)
    task = load_task(None)
    key = (2, Contact.CORNER_ON_TABLE)
    assert MODELS[key[1]].n_params == 4
    vals = combined_values(task, {key: [rocked, straight]}, max_cond=1e4)
    assert vals["table_offset"] == pytest.approx(rocked.theta()[1], abs=1e-15)
    assert "table_offset" not in combined_values(task, {key: [straight]}, max_cond=1e4)


def test_block_fold_equals_givens_and_solve_cache_is_a_fresh_computation() -> None:
    """The block Householder fold (numpy.linalg.qr) gives the row-by-row Givens factor
    (block=1) to rounding; solve's kept factor and cond() equal a fresh computation
    (numpy.linalg.cond)."""
    rng = np.random.default_rng(3)
    a = rng.normal(size=(150, 4))
    a[:, 1] = 1.0
    y = a @ rng.normal(size=4) + 1e-4 * rng.normal(size=150)
    d = rng.normal(size=(150, 2))
    fast = LSAccumulator(4, (0.01, 0.02))
    _fill(fast, a, y, d)
    assert fast.rss > 0.0  # folds the last block
    givens = LSAccumulator(4, (0.01, 0.02), block=1)
    _fill(givens, a, y, d)
    # R is unique up to the signs of its rows: compare |R| and the sign-fixed z
    for i, (rf, rg, zf, zg) in enumerate(zip(fast.r, givens.r, fast.z, givens.z, strict=True)):
        sign = math.copysign(1.0, rf[i]) * math.copysign(1.0, rg[i])
        assert np.allclose(rf, np.multiply(sign, rg), rtol=1e-12, atol=1e-12)
        assert np.allclose(zf, np.multiply(sign, zg), rtol=1e-10, atol=1e-12)
    assert fast.rss == pytest.approx(givens.rss, rel=1e-9)
    for q in [(0.01, 0.02), (0.011, 0.019), (0.01, 0.02)]:
        again = LSAccumulator(4, (0.01, 0.02))
        _fill(again, a, y, d)
        for got, ref in zip(fast.solve(q), again.solve(q), strict=True):
            assert np.array_equal(got, ref)
    r = np.array(fast.r)
    assert fast.cond() == float(np.linalg.cond(r / np.sqrt((r * r).sum(axis=0))))
    fast.add(a[0].tolist(), float(y[0]), d[0].tolist())  # a new row: solved again
    again.add(a[0].tolist(), float(y[0]), d[0].tolist())
    assert np.array_equal(fast.solve()[0], again.solve()[0])

"""Windowed least squares (core/window_ls.py) against batch numpy.linalg.lstsq."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from propid.core.errors import ConfigError
from propid.core.ident.window_ls import WindowedLS, WindowFit

TOL = 1e-9


def _batch(phi: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, float, float]:
    """(θ, R², σ) of one window, the paper's way (docs/model.md: SS_tot centred)."""
    theta = np.linalg.lstsq(phi, tau, rcond=None)[0]
    r = tau - phi @ theta
    ss_res = float(r @ r)
    d = tau - tau.mean()
    n, p = phi.shape
    sigma = math.sqrt(ss_res / (n - p)) if n > p else 0.0
    return theta, 1.0 - ss_res / float(d @ d), sigma


def _rel(a: object, b: np.ndarray) -> float:
    """max |a − b| / max |b| (parameters of different units, some possibly 0)."""
    b = np.asarray(b, dtype=float)
    return float(np.max(np.abs(np.asarray(a, dtype=float) - b)) / np.max(np.abs(b)))


def _check(fit: WindowFit, phi: np.ndarray, tau: np.ndarray, tol: float = TOL) -> None:
    theta, r2, sigma = _batch(phi, tau)
    assert _rel(fit.theta, theta) <= tol
    # R² = 1 − SS_res/SS_tot: absolute within [−1, 1]; relative beyond (a window whose τ is
    # almost constant can give R² = −229, whose 1e-9 absolute error is 4e-12 relative)
    assert abs(fit.r2 - r2) <= tol * max(1.0, abs(r2))
    assert abs(fit.sigma - sigma) <= tol * sigma
    assert fit.n == len(tau)


def _slide_rows(steps: int, start: int = 0, seed: int = 0, noise: float = 5e-4):
    """Realistic slide-regression rows [X, 1, −sin θ, −cos θ], τ = Y (docs/model.md, 50 Hz).

    θ rocks 0.6 ± 0.08 rad (period 2 s), X slides over 30 mm (period 6 s); mm-scale noise on
    X and Y, 1 mrad on θ. Reference geometry: M = 0.01, B = −80 mm, w = 12.7, L = 52.5 mm.
    """
    rng = np.random.default_rng(seed + start)
    t = (start + np.arange(steps)) / 50.0
    th = 0.6 + 0.08 * np.sin(2 * np.pi * t / 2.0)
    x = 0.015 + 0.015 * np.sin(2 * np.pi * t / 6.0)
    m, b, cx, cy = 0.01, -0.080, -0.00635, -0.0525
    aa, bb = cx + m * cy, cy - m * cx
    y = m * x + b - aa * np.sin(th) - bb * np.cos(th)
    thm = th + rng.normal(0.0, 1e-3, steps)
    phi = np.column_stack(
        [x + rng.normal(0.0, noise, steps), np.ones(steps), -np.sin(thm), -np.cos(thm)]
    )
    return phi, y + rng.normal(0.0, noise, steps), np.array([m, b, aa, bb])


# -- exact data ----------------------------------------------------------------------------


def test_exact_slide_data_recovers_theta_and_r2_is_one() -> None:
    steps = 400
    t = np.arange(steps) / 50.0
    th = 0.6 + 0.08 * np.sin(2 * np.pi * t / 2.0)
    x = np.linspace(0.0, 0.03, steps)
    truth = np.array([0.01, -0.08, -0.00635, -0.0525])
    phi = np.column_stack([x, np.ones(steps), -np.sin(th), -np.cos(th)])
    tau = phi @ truth
    w = WindowedLS(4, 30)
    fits = [w.update(r, y) for r, y in zip(phi.tolist(), tau.tolist(), strict=True)]
    assert all(f is None for f in fits[:29])
    for f in fits[29:]:
        assert f is not None
        assert _rel(f.theta, truth) <= TOL
        assert abs(f.r2 - 1.0) <= TOL
        assert 0.0 <= f.ss_res <= 1e-12 * f.ss_tot
        assert f.sigma <= 1e-6 * math.sqrt(f.ss_tot / 30)


def test_exact_data_without_intercept() -> None:
    """docs/model.md hole_corner_on_peg_side: τ = α cos θ + β sin θ, φ = [cos θ, sin θ]."""
    th = 0.3 + 0.4 * np.sin(np.arange(300) / 15.0)
    phi = np.column_stack([np.cos(th), np.sin(th)])
    truth = np.array([0.053, -0.08])
    w = WindowedLS(2, 30)
    for i, (r, y) in enumerate(zip(phi.tolist(), (phi @ truth).tolist(), strict=True)):
        f = w.update(r, y)
        if i >= 29:
            assert f is not None
            assert _rel(f.theta, truth) <= TOL
            assert abs(f.r2 - 1.0) <= TOL


def test_intercept_other_than_one_and_in_any_column() -> None:
    rng = np.random.default_rng(3)
    phi = rng.normal(size=(200, 3))
    phi[:, 2] = 0.1  # a constant column with an inexact binary value
    tau = phi @ np.array([1.5, -2.0, 7.0]) + rng.normal(0.0, 0.1, 200)
    w = WindowedLS(3, 12)
    for i in range(200):
        f = w.update(phi[i].tolist(), float(tau[i]))
        if i >= 11:
            _check(f, phi[i - 11 : i + 1], tau[i - 11 : i + 1])


# -- property test -------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(
    p=st.integers(1, 6),
    extra=st.integers(2, 30),
    intercept=st.booleans(),
    refactor=st.sampled_from([None, 1, 7, 1000]),
    seed=st.integers(0, 2**32 - 1),
    scale=st.floats(1e-4, 1e4),
    offset=st.floats(-3.0, 3.0),
)
# near-exact fit (1 − R² = 1.3e-7, 2 dof): the Schur-complement SS_res was 1.4e-9 off
@example(p=6, extra=2, intercept=False, refactor=7, seed=3586, scale=1.0, offset=0.0)
# almost constant τ: R² = −229
@example(p=1, extra=2, intercept=False, refactor=1000, seed=423672800, scale=1.0, offset=0.0)
def test_matches_batch_lstsq_on_random_data(
    p: int,
    extra: int,
    intercept: bool,
    refactor: int | None,
    seed: int,
    scale: float,
    offset: float,
) -> None:
    """Well-conditioned: column means within 3σ (with a 48σ offset, lstsq itself is off by
    ~1e-9 from the exact rational answer, so no 1e-9 comparison is meaningful)."""
    n = p + extra
    rng = np.random.default_rng(seed)
    steps = 3 * n + 20
    phi = offset * scale + scale * rng.normal(size=(steps, p))
    if intercept:
        phi[:, rng.integers(p)] = scale  # a constant column (value scale, so τ scales too)
    theta = rng.normal(size=p)
    tau = phi @ theta + 0.1 * scale * rng.normal(size=steps)
    w = WindowedLS(p, n, refactor_every=refactor)
    for i in range(steps):
        f = w.update(phi[i].tolist(), float(tau[i]))
        if i < n - 1:
            assert f is None
            continue
        _check(f, phi[i - n + 1 : i + 1], tau[i - n + 1 : i + 1])


# -- long streaming test -------------------------------------------------------------------


@pytest.mark.slow
def test_one_million_realistic_slides_stay_equal_to_lstsq() -> None:
    """10⁶ slides of ill-conditioned slide windows, one object; lstsq at 500 checkpoints."""
    n, chunk, total = 30, 20000, 1_000_000
    w = WindowedLS(4, n)
    update = w.update
    worst = 0.0
    conds = []
    for start in range(0, total, chunk):
        phi, tau, _ = _slide_rows(chunk, start)
        fits = [update(r, y) for r, y in zip(phi.tolist(), tau.tolist(), strict=True)]
        for k in range(n - 1, chunk, 2000):
            win = slice(k - n + 1, k + 1)
            _check(fits[k], phi[win], tau[win])
            worst = max(worst, _rel(fits[k].theta, _batch(phi[win], tau[win])[0]))
            conds.append(fits[k].cond)
    assert worst <= TOL
    assert min(conds) > 100.0  # the windows really are ill-conditioned
    assert w.rejected == 0


# -- single unknown (paper's σ test) -------------------------------------------------------


def test_single_unknown_is_window_mean_and_std() -> None:
    rng = np.random.default_rng(11)
    rho = 0.080 + rng.normal(0.0, 4e-4, 500)
    w = WindowedLS(1, 30)
    for i in range(500):
        f = w.update([1.0], float(rho[i]))
        if i >= 29:
            win = rho[i - 29 : i + 1]
            assert abs(f.theta[0] - win.mean()) <= 1e-14
            assert abs(f.sigma - win.std(ddof=1)) <= 1e-12 * win.std(ddof=1)
            assert f.ss_res == pytest.approx(f.ss_tot, rel=1e-12)
            assert abs(f.r2) <= 1e-12


def test_constant_tau_gives_nan_r2_and_zero_sigma() -> None:
    w = WindowedLS(1, 5)
    for _ in range(10):
        f = w.update([1.0], 0.25)
    assert f.theta == (0.25,)
    assert f.sigma == 0.0 and f.ss_tot == 0.0
    assert math.isnan(f.r2)


def test_window_equal_to_n_params_fits_exactly() -> None:
    rng = np.random.default_rng(2)
    phi = rng.normal(size=(20, 3))
    tau = rng.normal(size=20)
    w = WindowedLS(3, 3)
    for i in range(20):
        f = w.update(phi[i].tolist(), float(tau[i]))
        if i >= 2:
            theta = np.linalg.solve(phi[i - 2 : i + 1], tau[i - 2 : i + 1])
            assert _rel(f.theta, theta) <= 1e-9
            assert f.sigma == 0.0


# -- configuration -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"n_params": 4, "window": 3}, "window"),
        ({"n_params": 0}, "n_params"),
        ({"n_params": True}, "n_params"),
        ({"n_params": 2.0}, "n_params"),
        ({"n_params": 2, "window": 30, "refactor_every": 0}, "refactor_every"),
    ],
)
def test_bad_config_is_refused(kwargs: dict, key: str) -> None:
    with pytest.raises(ConfigError) as err:
        WindowedLS(**kwargs)
    assert err.value.key == key


def test_properties_and_reset() -> None:
    w = WindowedLS(2, 4)
    assert (w.n_params, w.window, w.full) == (2, 4, False)
    for i in range(4):
        w.update([1.0, float(i)], float(i))
    assert w.full
    w.reset()
    assert not w.full
    assert w.update([1.0, 0.0], 0.0) is None


# -- conditioning, rank deficiency ---------------------------------------------------------


def test_cond_is_that_of_the_column_scaled_window() -> None:
    phi, tau, _ = _slide_rows(200)
    w = WindowedLS(4, 30)
    for i in range(200):
        f = w.update(phi[i].tolist(), float(tau[i]))
    win = phi[-30:]
    want = np.linalg.cond(win / np.linalg.norm(win, axis=0))
    assert f.cond == pytest.approx(want, rel=1e-6)
    assert f.cond == f.cond  # cached


@pytest.mark.parametrize(
    "make",
    [
        lambda x: [x, x, 1.0],  # duplicated column
        lambda x: [x, 0.0, 1.0],  # zero column
        lambda x: [1.0, 2.0, x],  # two constant columns
        lambda x: [x, 2.0 * x, 1.0],  # proportional columns
    ],
)
def test_rank_deficient_window_reports_inf_cond_and_recovers(make) -> None:
    rng = np.random.default_rng(5)
    xs = rng.normal(size=40)
    w = WindowedLS(3, 10)
    for x in xs:
        f = w.update(make(float(x)), float(1.0 + x))
    assert f is not None
    assert f.cond == math.inf or f.cond > 1e12
    assert all(math.isnan(t) for t in f.theta)
    assert math.isnan(f.r2) and math.isnan(f.sigma)
    # Full-rank rows again: after a window of them the fit matches lstsq.
    phi = rng.normal(size=(30, 3))
    phi[:, 2] = 1.0
    tau = phi @ np.array([1.0, 2.0, 3.0]) + rng.normal(0.0, 0.01, 30)
    for i in range(30):
        f = w.update(phi[i].tolist(), float(tau[i]))
        if i >= 9:
            _check(f, phi[i - 9 : i + 1], tau[i - 9 : i + 1])


def test_constant_column_that_starts_varying() -> None:
    """A column constant for a while (pause) then varying: the fit follows lstsq."""
    rng = np.random.default_rng(9)
    steps = 200
    x = rng.normal(size=steps)
    c = np.where(np.arange(steps) < 80, 0.5, rng.normal(size=steps))
    phi = np.column_stack([x, c, np.ones(steps)])
    tau = phi @ np.array([1.0, -1.0, 0.3]) + rng.normal(0.0, 0.05, steps)
    w = WindowedLS(3, 20)
    for i in range(steps):
        f = w.update(phi[i].tolist(), float(tau[i]))
        if 19 <= i < 80:  # two constant columns: deficient
            assert math.isnan(f.r2) and f.cond == math.inf
        elif i >= 80:
            _check(f, phi[i - 19 : i + 1], tau[i - 19 : i + 1])


# -- bad input -----------------------------------------------------------------------------


def test_bad_rows_are_rejected_counted_and_do_not_disturb_the_window() -> None:
    rng = np.random.default_rng(4)
    phi = rng.normal(size=(60, 2))
    phi[:, 1] = 1.0
    tau = phi @ np.array([2.0, -1.0]) + rng.normal(0.0, 0.1, 60)
    bad = [
        ([math.nan, 1.0], 0.0),
        ([1.0, math.inf], 0.0),
        ([1.0, 1.0], math.nan),
        ([1.0, 1.0], -math.inf),
        ([1.0], 0.0),
        ([1.0, 1.0, 1.0], 0.0),
        (["a", 1.0], 0.0),
        ([1.0, 1.0], None),
        (None, 1.0),
        ([1e200, 1.0], 0.0),
    ]
    w = WindowedLS(2, 10)
    ref = WindowedLS(2, 10)
    for i in range(60):
        if i % 6 == 3:
            row, t = bad[(i // 6) % len(bad)]
            assert w.update(row, t) is None  # type: ignore[arg-type]
            assert w.last_reason
        f = w.update(phi[i].tolist(), float(tau[i]))
        g = ref.update(phi[i].tolist(), float(tau[i]))
        assert (f is None) == (g is None)
        if f is not None:
            assert f.theta == pytest.approx(g.theta, rel=1e-12, abs=1e-12)
            _check(f, phi[i - 9 : i + 1], tau[i - 9 : i + 1])
    assert w.rejected == 10
    assert ref.rejected == 0 and ref.last_reason is None


def test_accepts_tuples_numpy_rows_and_ints() -> None:
    w = WindowedLS(2, 3)
    w.update((1, 0), 1)
    w.update(np.array([1.0, 1.0]), np.float64(2.0))
    f = w.update([1.0, 2.0], 3)
    assert f is not None
    assert f.theta == pytest.approx((1.0, 1.0))
    assert f.r2 == pytest.approx(1.0)


def test_prefill_equals_update_row() -> None:
    """prefill (rows stored without a fit until the window is full) leaves the state
    update_row on each row would, rejected rows included."""
    rng = np.random.default_rng(5)
    rows = [(float(v), 1.0, float(rng.normal()), float(rng.normal())) for v in rng.normal(size=50)]
    rows[3] = (math.nan, 1.0, 0.0, 0.0)
    for n in (5, 29, 40, 50):
        a, b = WindowedLS(3, 30), WindowedLS(3, 30)
        a.prefill(rows[:n])
        for r in rows[:n]:
            b.update_row(r)
        assert (a._rows, a._head, a._state, a._since, a.rejected) == (
            b._rows,
            b._head,
            b._state,
            b._since,
            b.rejected,
        )

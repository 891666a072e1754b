"""The straight-line kernels (core/ident/ls_kernels.py, core/ident/excitation_kernels.py)
against the loops they unroll (core/ident/ls_loops.py, ExcitationWindow's loops): the same
rows through both paths give bit-identical fits and states, step by step."""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from propid.core.ident import acceptance, ls_kernels, ls_loops, window_ls
from propid.core.ident.acceptance import ExcitationWindow
from propid.core.ident.window_ls import WindowedLS, WindowFit

Rows = list[tuple[float, ...]]


def _bits(values: object) -> Iterator[bytes]:
    """Every float in a nested structure as its 8 bytes (NaN and −0.0 included)."""
    if isinstance(values, float):
        yield struct.pack("<d", values)
    elif isinstance(values, list | tuple):
        for v in values:
            yield from _bits(v)
    else:
        yield repr(values).encode()


def _fit(fit: WindowFit | None) -> list[bytes]:
    if fit is None:
        return [b"None"]
    return list(_bits((fit.theta, fit.r2, fit.sigma, fit.ss_res, fit.ss_tot, fit.n, fit.rows)))


def _state(w: WindowedLS) -> list[bytes]:
    lay = w._layout
    shape = None if lay is None else (lay.cols, lay.intercept, lay.intercept_value, lay.dof)
    return list(_bits((tuple(w._state), w._ref, w._const, w._deficient, w._since, shape)))


def _drive(rows: Rows, p: int, every: int | None) -> tuple[list, list[Callable | None]]:
    """(per-step fit and state bits, the solve used at each step) of one WindowedLS."""
    w = WindowedLS(p, 30, every)
    steps, used = [], []
    for r in rows:
        fit = w.update_row(r)
        steps.append((_fit(fit), _state(w)))
        used.append(None if w._layout is None else w._layout.kernel.solve)
    return steps, used


def _both(rows: Rows, p: int, every: int | None = None) -> list:
    """Drive the kernel path and the loops on ``rows``; assert equal bits; return the fits
    of the kernel path."""
    fast, used = _drive(rows, p, every)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(window_ls, "KERNELS", {})
        slow, used_slow = _drive(rows, p, every)
    kernels = {k.solve for k in ls_kernels.KERNELS.values()}
    assert any(u in kernels for u in used), "the kernel path never ran"
    assert not any(u in kernels for u in used_slow)
    for i, (a, b) in enumerate(zip(fast, slow, strict=True)):
        assert a == b, f"step {i}: kernel and loops differ"
    w = WindowedLS(p, 30, every)
    return [w.update_row(r) for r in rows]


# -- data ----------------------------------------------------------------------------------


def _slide(steps: int, seed: int, rock: float = 0.08, noise: float = 5e-4) -> Rows:
    """[X, 1, −sin θ, −cos θ], τ = Y (corner_on_table, docs/model.md) with noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(steps) / 50.0
    th = 0.6 + rock * np.sin(2 * np.pi * t / 2.0) + rng.normal(0.0, 1e-3, steps)
    x = 0.015 + 0.015 * np.sin(2 * np.pi * t / 6.0) + rng.normal(0.0, noise, steps)
    y = 0.01 * x - 0.08 + 0.0058 * np.sin(th) + 0.0525 * np.cos(th) + rng.normal(0, noise, steps)
    z = zip(x.tolist(), th.tolist(), y.tolist(), strict=True)
    out: Rows = [(a, 1.0, -math.sin(b), -math.cos(b), c) for a, b, c in z]
    return out


def _exact_slide(steps: int, intercept: float = 1.0) -> Rows:
    t = np.arange(steps) / 50.0
    th = 0.6 + 0.08 * np.sin(2 * np.pi * t / 2.0)
    x = np.linspace(0.0, 0.03, steps)
    truth = (0.01, -0.08 / intercept, -0.00635, -0.0525)
    out: Rows = []
    for a, b in zip(x.tolist(), th.tolist(), strict=True):
        phi = (a, intercept, -math.sin(b), -math.cos(b))
        out.append((*phi, math.fsum(f * g for f, g in zip(phi, truth, strict=True))))
    return out


def _corner(steps: int, seed: int, rock: float = 0.1, noise: float = 1e-4) -> Rows:
    """[cos θ, sin θ], τ = X cos θ + Y sin θ − w/2 (hole_corner_on_peg_side)."""
    rng = np.random.default_rng(seed)
    th = 0.6 + rock * np.sin(np.arange(steps) / 7.0) + rng.normal(0.0, 1e-3, steps)
    e = rng.normal(0.0, noise, steps)
    return [
        (math.cos(a), math.sin(a), 0.01 * math.cos(a) + 0.02 * math.sin(a) + n)
        for a, n in zip(th.tolist(), e.tolist(), strict=True)
    ]


def _single(steps: int, seed: int, offset: float = 0.01, phi: float = 1.0) -> Rows:
    rng = np.random.default_rng(seed)
    return [(phi, offset + v) for v in rng.normal(0.0, 1e-4, steps).tolist()]


# -- window least squares ------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(3))
def test_slide_rows(seed: int) -> None:
    _both(_slide(400, seed), 4)


def test_slide_random_gaussian_columns_and_intercept_value() -> None:
    rng = np.random.default_rng(7)
    rows: Rows = [(a, 2.5, b, c, d) for a, b, c, d in rng.normal(size=(300, 4)).tolist()]
    _both(rows, 4)


def test_slide_ill_conditioned() -> None:
    """θ rocks by 1 mrad: centred −sin θ and −cos θ almost collinear (cond ~ 1e6)."""
    _both(_slide(400, 3, rock=1e-3, noise=1e-6), 4)


def test_slide_exact_constraint_uses_direct_ss() -> None:
    fits = _both(_exact_slide(300), 4) + _both(_exact_slide(300, intercept=3.0), 4)
    assert any(f is not None and f.ss_res < 1e-5 * f.ss_tot for f in fits)


def test_slide_rank_deficient_between_refactorisations() -> None:
    """X = 0.02 (−sin θ) + 0.01 for 100 samples: the kernel's Cholesky fails (NaN fit) while
    the whitening is still valid; then the window recovers."""
    rows = _slide(400, 4)
    rows[150:250] = [(0.02 * s + 0.01, 1.0, s, c, y) for _, _, s, c, y in rows[150:250]]
    fits = _both(rows, 4, every=10**6)
    assert any(f is not None and math.isnan(f.theta[0]) for f in fits[200:250])
    assert not math.isnan(fits[-1].theta[0])


def test_slide_rewhitening_and_refactorisations() -> None:
    """X's swing grows 100-fold: C_JJ leaves I, T is re-whitened (C_JJ = I exactly)."""
    rows = _slide(600, 5)
    rows[300:] = [(100.0 * x, o, s, c, y + x) for x, o, s, c, y in rows[300:]]
    rewhitened = 0
    w = WindowedLS(4, 30, 10**6)
    for r in rows:
        w.update_row(r)
        g = w._state.gram
        rewhitened += len(g) == 4 and all(
            g[i][j] == float(i == j) for i in range(3) for j in range(3)
        )
    assert rewhitened > 0
    _both(rows, 4, every=10**6)
    _both(rows, 4)  # and with the default refactorisations


def test_slide_bad_rows_and_constant_column_change() -> None:
    rows = _slide(300, 6)
    rows[100] = (math.nan, 1.0, 0.0, 0.0, 0.0)
    rows[140:150] = [(x, 1.5, s, c, y) for x, _, s, c, y in rows[140:150]]
    _both(rows, 4)


@pytest.mark.parametrize("seed", range(3))
def test_corner_rows(seed: int) -> None:
    _both(_corner(400, seed), 2)


def test_corner_exact_ill_conditioned_and_refactor_free() -> None:
    exact = _corner(300, 0, noise=0.0)
    fits = _both(exact, 2)
    assert any(f is not None and f.ss_res < 1e-5 * f.ss_tot for f in fits)
    _both(_corner(300, 1, rock=1e-3, noise=1e-7), 2)
    _both(_corner(300, 2), 2, every=10**6)


def test_corner_pause_is_deficient_then_recovers() -> None:
    """θ constant for 80 samples: rank 1 inside the kernel (no refactorisation), then two
    constant columns at a refactorisation."""
    rows = _corner(400, 3)
    rows[150:230] = [rows[150]] * 80
    fits = _both(rows, 2, every=10**6)
    assert any(f is not None and math.isnan(f.theta[0]) for f in fits[180:230])
    fits = _both(rows, 2)
    assert any(f is not None and math.isnan(f.theta[0]) for f in fits[180:230])
    assert not math.isnan(fits[-1].theta[0])


def test_single_unknown() -> None:
    _both(_single(300, 0), 1)
    _both(_single(300, 1, offset=1e3, phi=3.0), 1, every=10**6)
    rows = _single(300, 2)
    rows[100:160] = [(1.0, 0.25)] * 60  # constant τ: SS_tot = 0, R² NaN
    fits = _both(rows, 1)
    assert any(f is not None and math.isnan(f.r2) for f in fits)


# -- excitation window ---------------------------------------------------------------------


def _excitation(rows: Rows, p: int, window: int) -> list[list[bytes]]:
    exc = ExcitationWindow(p, window)
    out = []
    for r in rows:
        exc.push(r, window)
        out.append(list(_bits((exc.g, exc.bound()))))
    return out


@pytest.mark.parametrize("p", [2, 4])
def test_excitation_kernels_equal_the_loops(p: int) -> None:
    rows = _slide(300, 8) if p == 4 else _corner(300, 8)
    rows[100:140] = [rows[100]] * 40  # singular: bound inf
    rows[200:210] = [(0.0,) * (p + 1)] * 10  # a zero column
    rng = np.random.default_rng(9)
    rows += [tuple(r) for r in rng.normal(size=(100, p + 1)).tolist()]
    for window in (30, 5):  # window 5: the Gram matrix is recomputed every 20 samples
        fast = _excitation(rows, p, window)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(acceptance, "EXCITATION_KERNELS", {})
            slow = _excitation(rows, p, window)
        assert fast == slow
        assert any(math.isinf(struct.unpack("<d", s[-1])[0]) for s in fast)


def test_other_shapes_use_the_loops() -> None:
    assert window_ls.kernel_for(3, None) is ls_loops.RAW
    assert window_ls.kernel_for(4, 0) is ls_loops.CENTRED
    assert window_ls.kernel_for(4, 1) is ls_kernels.KERNELS[4, 1]

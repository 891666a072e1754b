"""A slide rocked too weakly to determine the peg, completed by the insertion
(core/ident/valley.py): exact data recover every property to 1e-9, a determined slide has
no valley, and the segmenter takes the insertion on it (the ``weak_rocking`` style)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from propid.core.ident.estimator import LSAccumulator
from propid.core.ident.second_opinion import VALLEY
from propid.core.ident.segmenter import Segmenter
from propid.core.ident.valley import fit_insertion, fit_valley, valley
from propid.core.model.properties import Contact
from propid.core.model.regressors import MODELS
from propid.core.sim.styles import style_trial
from propid.core.sim.trial import run_trial
from propid.core.stream.decimate import Decimator

W, L, M, B, ALPHA = 0.0127, 0.0525, 0.02, -0.08, 0.053
BETA = M * ALPHA + B
MAX_COND = 1.0e4


def _slide(rock_deg: float, n: int = 120) -> LSAccumulator:
    """Exact slide rows: the left bottom corner on y = Mx + B while the peg rocks by
    ``rock_deg`` about 25° (docs/model.md ``corner_on_table``)."""
    acc = LSAccumulator(4)
    for i in range(n):
        th = math.radians(25.0 + rock_deg * math.sin(0.21 * i))
        xc = 0.01 + 0.0003 * i
        x = xc + 0.5 * W * math.cos(th) - L * math.sin(th)
        y = M * xc + B + 0.5 * W * math.sin(th) + L * math.cos(th)
        acc.add((x, 1.0, -math.sin(th), -math.cos(th)), y)
    return acc


def _insertion(n: int = 30) -> list[tuple[float, float, float]]:
    """Exact 1-contact insertion: the hole corner (α, Mα + B) on the peg's left side
    x_T = −w/2 while the peg turns from 34° to 26° and slides along it."""
    out = []
    for i in range(n):
        th = math.radians(34.0 - 8.0 * i / (n - 1))
        yt = -0.02 - 0.0004 * i  # the contact point along the side (tool frame)
        c, s = math.cos(th), math.sin(th)
        x = ALPHA - (c * -0.5 * W - s * yt)
        y = BETA - (s * -0.5 * W + c * yt)
        out.append((x, y, th))
    return out


def test_a_weakly_rocked_slide_has_one_undetermined_direction() -> None:
    acc = _slide(0.5)
    assert not acc.excited(MAX_COND)
    vl = valley(acc, MAX_COND)
    assert vl is not None and vl.cond3 <= MAX_COND
    # its line of equally good fits holds the truth: the slope is determined, w is not
    values = [vl.values(s) for s in (-0.5, 0.0, 0.5)]
    assert max(abs(v["table_slope"] - M) for v in values) < 1e-5
    assert abs(values[0]["peg_width"] - values[2]["peg_width"]) > 0.01


def test_the_insertion_on_the_valley_recovers_every_property_exactly() -> None:
    vl = valley(_slide(0.5), MAX_COND)
    assert vl is not None
    fit = fit_insertion(vl, _insertion())
    assert fit is not None
    truth = {
        "table_slope": M, "table_offset": B, "peg_width": W, "peg_length": L,
        "hole_corner_x": ALPHA, "hole_corner_y": BETA,
    }  # fmt: skip
    for key, value in truth.items():
        assert fit.values[key] == pytest.approx(value, abs=1e-9), key
    assert fit.ss_res < 1e-20
    assert fit.r2 == pytest.approx(1.0, abs=1e-12)


def test_a_peg_that_does_not_turn_leaves_the_valley_unresolved() -> None:
    """At the slide's own angle the valley's direction moves the peg's side and the hole
    corner alike: the window cannot tell s (the fit's columns are collinear)."""
    vl = valley(_slide(0.5), MAX_COND)
    assert vl is not None
    still = [(x, y, math.radians(25.0)) for x, y, _ in _insertion()]
    fit = fit_insertion(vl, still)
    assert fit is None or fit.cond > 1.0e5


def test_a_rocked_slide_has_no_valley_its_estimate_stands() -> None:
    acc = _slide(6.0)
    assert acc.excited(MAX_COND)
    assert valley(acc, MAX_COND) is None


def test_a_slide_of_fewer_rows_than_parameters_has_no_valley() -> None:
    assert valley(_slide(0.5, n=4), MAX_COND) is None


@pytest.mark.slow
def test_the_segmenter_takes_the_insertion_on_the_valley_of_a_weakly_rocked_slide() -> None:
    dec = Decimator()
    samples, geometry = [], None
    for raw, truth in run_trial(style_trial("weak_rocking")):
        samples.extend(dec.update(raw))
        geometry = truth.geometry
    assert geometry is not None
    seg = Segmenter(details=False)
    anchored: dict[str, float] = {}
    for s in samples:
        seg.step(s)
        if seg.subtask == 4 and not anchored:  # the 2-contact insertion entered
            anchored = dict(seg._store.anchored)
    assert seg.reconsidered.get(VALLEY) == 1
    assert [iv.subtask for iv in seg.intervals()] == [1, 2, 3, 4, 5, 6, 7]
    acc = seg._store.accumulators[(2, Contact.CORNER_ON_TABLE)][-1]
    assert not acc.excited(seg.config.attempt_max_cond)  # the slide alone: no peg
    props = geometry.as_properties()
    for key in ("peg_width", "peg_length", "table_offset", "hole_corner_x"):
        assert abs(anchored[key] - props[key]) < 1.0e-3, key
    assert np.isfinite(list(anchored.values())).all()
    # the slide's estimate is reported, pinned at the insertion's point with its std
    est = seg.estimates().properties
    for key in ("peg_width", "peg_length", "table_offset", "hole_depth"):
        assert key in est and 0.0 < est[key].std < 1e-3, key


def test_the_pseudo_row_pins_the_slide_at_the_insertions_point_and_its_std_follows() -> None:
    vl = valley(_slide(0.5), MAX_COND)
    assert vl is not None
    fit = fit_insertion(vl, _insertion())
    assert fit is not None
    acc = _slide(0.5)
    phi, tau = vl.pseudo_row(fit.s, 1.0)
    acc.add(phi, tau)
    assert acc.excited(MAX_COND)
    props = MODELS[Contact.CORNER_ON_TABLE].to_props
    assert props is not None
    theta = acc.theta()
    assert theta is not None
    for got, want in zip(props(theta, ()), (M, B, W, L), strict=True):
        assert got == pytest.approx(want, abs=1e-9)
    # with noise on the slide, the std along the valley is σ_s, and the peg width's std
    # holds σ_s · |∂w/∂s| (the first-order directions add their own)
    rng = np.random.default_rng(3)
    rows = LSAccumulator(4)
    for i in range(120):
        th = math.radians(25.0 + 0.5 * math.sin(0.21 * i))
        xc = 0.01 + 0.0003 * i
        x = xc + 0.5 * W * math.cos(th) - L * math.sin(th)
        y = M * xc + B + 0.5 * W * math.sin(th) + L * math.cos(th) + rng.normal(0, 2e-5)
        rows.add((x, 1.0, -math.sin(th), -math.cos(th)), y)
    noise = math.sqrt(rows.rss / (rows.n - 4))
    v = np.array(vl.v)
    g = v / (v @ v)
    dw = (vl.values(1e-3)["peg_width"] - vl.values(-1e-3)["peg_width"]) / 2e-3
    for s_std in (1e-3, 1e-2):
        pinned = rows.copy()
        phi, tau = vl.pseudo_row(fit.s, noise / s_std)
        pinned.add(phi, tau)
        th_hat, cov, _ = pinned.solve()
        assert math.sqrt(float(g @ cov @ g)) == pytest.approx(s_std, rel=0.01)
        jac = np.array(
            [
                (np.array(props(tuple(th_hat + h), ())) - np.array(props(tuple(th_hat - h), ())))
                / 2e-7
                for h in np.eye(4) * 1e-7
            ]
        ).T
        assert math.sqrt(float(jac[2] @ cov @ jac[2])) >= 0.99 * abs(dw) * s_std


def test_the_slides_windows_fit_its_valley_and_the_insertions_do_not() -> None:
    """Whatever s: the slide's own samples, rocked further than the rows the valley came
    from, fit it at their best s; the insertion's (the corner in the hole) do not."""
    vl = valley(_slide(0.5), MAX_COND)
    assert vl is not None
    slide = []
    for i in range(30):
        th = math.radians(25.0 + 1.5 * math.sin(0.3 * i))
        xc = 0.03 + 0.0003 * i
        x = xc + 0.5 * W * math.cos(th) - L * math.sin(th)
        y = M * xc + B + 0.5 * W * math.sin(th) + L * math.cos(th)
        slide.append((x, y, th))
    assert fit_valley(vl, slide) < 1e-9
    assert fit_valley(vl, _insertion()) > 5e-4
    assert fit_valley(vl, []) == math.inf


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 2, 6, 12])
def test_other_weakly_rocked_slides_reach_every_subtask(seed: int) -> None:
    """The weak-rocking operator on other seeds. Before the valley, 0, 2 and 6 never
    reached the 1-contact insertion; at its first commit, 2 and 6 lifted off in it (2: the
    slide had taken an insertion window; 6: the refit's hole corner) and 0 and 12 missed
    complete (s refitted over the 2-contact insertion's samples)."""
    style = style_trial("weak_rocking")
    trial = replace(style, seed=seed)
    dec = Decimator()
    samples = []
    for raw, _truth in run_trial(trial):
        samples.extend(dec.update(raw))
    seg = Segmenter(details=False)
    for s in samples:
        seg.step(s)
    assert [iv.subtask for iv in seg.intervals()] == [1, 2, 3, 4, 5, 6, 7]
    assert seg.reconsidered.get(VALLEY) == 1

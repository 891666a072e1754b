"""A slide rocked too weakly to determine the peg, completed by the insertion
(core/ident/valley.py): exact data recover every property to 1e-9, a determined slide has
no valley, and the segmenter takes the insertion on it (the ``weak_rocking`` style)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from propid.core.ident.estimator import LSAccumulator
from propid.core.ident.second_opinion import VALLEY
from propid.core.ident.segmenter import Segmenter
from propid.core.ident.valley import fit_insertion, valley
from propid.core.model.properties import Contact
from propid.core.sim.styles import style_trial
from propid.core.sim.trial import run_trial
from propid.core.stream.decimate import Decimator

W, L, M, B, ALPHA = 0.0127, 0.0525, 0.02, -0.08, 0.053
BETA = M * ALPHA + B
MAX_COND = 1.0e4


def _slide(rock_deg: float, n: int = 120) -> LSAccumulator:
    """Exact slide rows: the left bottom corner on y = Mx + B while the peg rocks by
    ``rock_deg`` about 25° (MODEL.md ``corner_on_table``)."""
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

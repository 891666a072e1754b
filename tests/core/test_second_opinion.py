"""Two places where an uncalibrated rig's earlier estimates mislead a later step, and what
the segmenter's anchored values (the refit with the compliance unknown) do there:

- a refused transition is tested again at a refit of the cycle's rows and the candidate
  window's (``SegmenterConfig.second_opinion``, core/ident/anchor.py ``reconsider``);
- the joint refinement also fits from the anchored values (``Segmenter.refine_start``) and
  keeps that fit when its robust likelihood is clearly higher (core/ident/refine.py).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from propid.core.errors import ConfigError
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.plausibility import corner_on_table_line
from propid.core.ident.refine import RefineConfig, refine_data
from propid.core.ident.segmenter import Segmenter
from propid.core.model.properties import Geometry
from propid.core.sim.kinematic import KinematicConfig, Trial, kinematic_trial

ALL = [2, 3, 4, 5, 6, 7]


def _geometry(w: float, length: float, m: float, b: float, a: float, rho: float, d: float):
    return Geometry(peg_width=w, peg_length=length, table_slope=m, table_offset=b,
                    hole_corner_x=a, hole_corner_y=m * a + b, hole_right_wall=rho,
                    hole_depth=d)  # fmt: skip


#: A slow push (44 % at 0.31 Hz: 1.3 cycles over the 4 s slide) on a 0.21 mm/N arm, a
#: 28° table slope's worth of friction (μ 0.28): the slide's chained table line is off, so
#: the 1-contact insertion's windows put the hole corner off it and are refused (a rig
#: trial of bench/accuracy.py, seed 121, its values rounded).
_SLOW_PUSH = _geometry(0.01534, 0.04134, 0.0481, -0.08113, 0.05226, 0.08358, 0.0280)


def _slow_push(seed: int) -> KinematicConfig:
    return KinematicConfig(
        geometry=_SLOW_PUSH, seed=seed, pos_noise=2.8e-5, angle_quant=math.radians(0.041),
        contact_force=2.53, slide_tilt=math.radians(35.2), rock_amplitude=math.radians(3.76),
        push_variation=0.44, push_hz=0.31, friction=0.28, compliance=0.207e-3,
        angular_compliance=0.0519, outliers=0.003, complete_s=1.0,
    )  # fmt: skip


def _entered(seg: Segmenter, trial: Trial) -> list[tuple[int, int]]:
    return [
        (e.subtask, e.stamp_ns) for s in trial.samples for e in seg.step(s) if e.kind == "enter"
    ]


def test_a_refused_insertion_is_taken_on_a_second_opinion() -> None:
    """Without a second opinion the insertion is entered 3.5 s late and nothing after it;
    with it, every subtask, the 2-contact insertion and complete within 3 samples of the
    truth, the 1-contact insertion and the seat within 25 (21 and 11 samples late: the
    refit's table line is still off by the arm's deflection on the slide)."""
    tr = kinematic_trial(_slow_push(121))
    true_start = {s: runs[0][0] for s, runs in tr.intervals().items()}
    off = Segmenter(config=SegmenterConfig(second_opinion=False), details=False)
    stuck = _entered(off, tr)
    assert [s for s, _ in stuck] == [2, 3]  # the insertion only long after, then stuck
    assert stuck[1][1] - true_start[3] > 150 * 20_000_000
    assert off.refusals["hole corner off the table line"] > 100 and off.reconsidered == {}
    seg = Segmenter(details=False)
    got = _entered(seg, tr)
    assert [s for s, _ in got] == ALL
    # the chained table line is off: the refit with the window, not the line test
    assert seg.reconsidered == {"refit with the window": 1}
    state = seg.update(replace(tr.samples[-1], stamp_ns=tr.samples[-1].stamp_ns + 20_000_000))
    assert state.to_dict()["second_opinions"] == {"refit with the window": 1}
    # the slide's own windows taken for the insertion were refused on the second opinion
    # too (their corner is off the refit's table line): no boundary before its truth
    assert seg.refusals["hole corner off the table line"] > 0
    off_by = {s: abs(stamp - true_start[s]) for s, stamp in got[:-1]}  # release: the force
    assert off_by[4] <= 3 * 20_000_000 and off_by[6] <= 3 * 20_000_000, off_by
    assert off_by[3] <= 25 * 20_000_000 and off_by[5] <= 25 * 20_000_000, off_by
    c, ct = seg.live_correction["arm_compliance"], seg.live_correction["arm_angular_compliance"]
    assert c == pytest.approx(0.207e-3, rel=0.25) and ct == pytest.approx(0.0519, rel=0.5)


def test_a_corner_on_the_table_line_is_found_where_the_free_fit_wanders() -> None:
    """Exact data of a peg turning by 1° about the hole corner on the table line: the
    constrained fit finds the corner's x to 1e-12 and passes a zero tolerance's worth
    of residual; a slide (the peg translated along the table) does not fit it."""
    w, m, b, alpha = 0.015, 0.02, -0.08, 0.05
    beta = m * alpha + b
    known = {"peg_width": w, "table_slope": m, "table_offset": b}
    turn = []
    for i in range(30):
        th = math.radians(40.0 + i / 29.0)
        c, s = math.cos(th), math.sin(th)
        # the tip on the line through the corner along the side: (X − α) c + (Y − β) s = w/2
        u = -0.03 - 0.0005 * i  # along the side
        turn.append((alpha + 0.5 * w * c - u * s, beta + 0.5 * w * s + u * c, th))
    got = corner_on_table_line(turn, known, 1e-12)
    assert got == pytest.approx(alpha, abs=1e-12)
    slide = [(x + 0.0004 * i * math.sqrt(1 / (1 + m * m)), y + 0.0004 * i * m, th)
             for i, (x, y, th) in enumerate([turn[0]] * 30)]  # fmt: skip
    assert corner_on_table_line(slide, known, 5e-4) is None
    assert corner_on_table_line(turn, {"peg_width": w}, 1.0) is None  # line unknown


def test_second_opinion_is_checked() -> None:
    with pytest.raises(ConfigError, match="second_opinion"):
        SegmenterConfig(second_opinion=1)  # type: ignore[arg-type]


#: Rocking of 3.3° on the slide: its linear fit (the refinement's own start) puts w and L
#: 20 mm off, and the refinement settles there.
_WEAK_ROCKING = _geometry(0.0116, 0.0569, 0.0337, -0.0838, 0.0525, 0.0752, 0.0446)


@pytest.mark.parametrize("seed", [0, 3])
def test_the_refinement_fits_from_the_anchored_values_too(seed: int) -> None:
    cfg = KinematicConfig(
        geometry=_WEAK_ROCKING, seed=seed, contact_force=2.5, slide_tilt=math.radians(25.7),
        rock_amplitude=math.radians(3.3), push_variation=0.47, push_hz=0.53, friction=0.14,
        compliance=0.05e-3, angular_compliance=0.0126, angle_quant=math.radians(0.045),
    )  # fmt: skip
    seg = Segmenter(details=False, refine=RefineConfig())
    for s in kinematic_trial(cfg).samples:
        seg.step(s)
    assert seg.refiner is not None
    truth = _WEAK_ROCKING.as_properties()
    keys = [k for k in truth if k != "table_slope"]

    def worst(res) -> float:
        return max(abs(res.estimates[k]["value"] - truth[k]) for k in keys)

    alone = seg.refiner.result(seg.intervals())
    both = seg.refiner.result(seg.intervals(), seg.refine_start)
    assert worst(alone) > 5e-3  # the case is real: the contacts-alone start goes astray
    assert worst(both) < 1e-4
    assert "fitted from the segmenter's anchored values" in both.notes
    for k in keys:  # and its error bars cover it
        e = both.estimates[k]
        assert abs(e["value"] - truth[k]) <= 3 * e["std"], k


def test_a_start_at_the_same_minimum_changes_nothing() -> None:
    """Where the contacts-alone start reaches the minimum, a start elsewhere near it does
    not replace it: the result is the same, bit for bit."""
    seg = Segmenter(details=False, refine=RefineConfig())
    for s in kinematic_trial(KinematicConfig(seed=2)).samples:
        seg.step(s)
    assert seg.refiner is not None
    rows = seg.refiner.rows(seg.intervals())
    plain = refine_data(rows)
    start = {k: e["value"] * (1 + 1e-4) for k, e in plain.estimates.items()}
    again = refine_data(rows, start=start)
    assert again.estimates == plain.estimates
    assert np.isfinite(plain.cost)


#: A peg that turns by 0.35° over the 1-contact insertion's window (rig seed 109 of
#: bench/accuracy.py, its values rounded): the window's R² fails outright.
_STILL_PEG = _geometry(0.01912, 0.05868, 0.0019, -0.07644, 0.05182, 0.09289, 0.02864)


def _still_peg(seed: int) -> KinematicConfig:
    return KinematicConfig(
        geometry=_STILL_PEG, seed=seed, pos_noise=2.07e-5, angle_quant=math.radians(0.054),
        contact_force=2.25, slide_tilt=math.radians(39.9), rock_amplitude=math.radians(7.45),
        push_variation=0.434, push_hz=0.609, friction=0.289, compliance=0.213e-3,
        angular_compliance=0.0532, outliers=0.003, complete_s=1.0,
    )  # fmt: skip


def test_an_insertion_the_peg_barely_turns_in_is_the_corner_on_the_table_line() -> None:
    """Without a second opinion the segmenter stays in the slide (the insertion's windows
    never pass); with it the corner on the refit's table line
    is the test (once), every subtask is entered, and the anchored corner is within 0.5 mm
    of the truth."""
    from propid.core.ident.second_opinion import UNEXCITED

    tr = kinematic_trial(_still_peg(109))
    true_start = {s: runs[0][0] for s, runs in tr.intervals().items()}
    off = Segmenter(config=SegmenterConfig(second_opinion=False), details=False)
    stuck = _entered(off, tr)
    assert [s for s, _ in stuck] == [2]
    seg = Segmenter(details=False)
    got = _entered(seg, tr)
    assert [s for s, _ in got] == ALL
    assert seg.reconsidered.get(UNEXCITED) == 1
    assert abs(got[1][1] - true_start[3]) <= 3 * 20_000_000
    assert seg._anchor is not None
    for key in ("hole_corner_x", "hole_corner_y"):
        assert abs(seg._anchor.values[key] - _STILL_PEG.as_properties()[key]) < 5e-4, key

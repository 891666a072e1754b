"""The segmenter corrects its live tests for the arm compliance its refit found (issue 9,
item 3: the live segmenter uses what it has learned), from the next subtask on."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from propid.core.errors import ConfigError
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.history import SampleHistory
from propid.core.ident.inputs import InputCheck
from propid.core.ident.segmenter import Segmenter
from propid.core.model.properties import Geometry
from propid.core.sim.kinematic import KinematicConfig, kinematic_trial
from propid.core.stream.sample import Sample

ALL = [2, 3, 4, 5, 6, 7]


def _sample(k: int, rng: np.random.Generator) -> Sample:
    x, y, th, fx, fy, tq = rng.normal(0.0, [0.01, 0.01, 0.3, 1.0, 2.0, 0.05])
    return Sample(k * 20_000_000, x=x, y=y, theta=th, vx=0.0, vy=0.0, omega=0.0,
                  fx=fx, fy=fy, torque=tq, switch=False)  # fmt: skip


def test_recorrected_history_equals_one_corrected_from_the_start() -> None:
    """Changing the correction moves every held pose and the window's spread exactly as
    if the samples had been admitted with the new correction."""
    rng = np.random.default_rng(0)
    samples = [_sample(k, rng) for k in range(200)]
    c0, t0, c1, t1 = 1e-4, 0.02, 2.6e-4, 0.07

    def held(c: float, ct: float) -> SampleHistory:
        check, hist = InputCheck(c, ct), SampleHistory(30, 120, 0.05)
        for s in samples:
            admitted = check.admit(s)
            assert not isinstance(admitted, str)
            hist.push(admitted[0], admitted[1], s.fx, s.torque)
        return hist

    moved = held(c0, t0)
    moved.spread2()  # sums up to date in the old frame
    moved.recorrect(c1 - c0, t1 - t0)
    fresh = held(c1, t1)
    got, want = (np.array(h.poses(h.oldest(120)), dtype=float) for h in (moved, fresh))
    assert got.shape == (120, 6)
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-12)
    assert moved.spread2() == pytest.approx(fresh.spread2(), rel=1e-9)


def test_input_check_learns_a_correction() -> None:
    check = InputCheck(None, None)
    s = _sample(1, np.random.default_rng(1))
    raw = check.admit(s)
    assert not isinstance(raw, str) and check.correction == (0.0, 0.0)
    check.correct(2e-4, 0.05)
    later = Sample(s.stamp_ns + 1, **{k: getattr(s, k) for k in
                   ("x", "y", "theta", "vx", "vy", "omega", "fx", "fy", "torque")},
                   switch=False)  # fmt: skip
    got = check.admit(later)
    assert not isinstance(got, str)
    assert got[0][0] == pytest.approx(s.x - 2e-4 * s.fx, abs=1e-15)
    assert got[0][1] == pytest.approx(s.y - 2e-4 * s.fy, abs=1e-15)
    assert got[0][4] == pytest.approx(s.theta - 0.05 * s.torque, abs=1e-15)


def test_learn_compliance_is_checked() -> None:
    with pytest.raises(ConfigError, match="learn_compliance"):
        SegmenterConfig(learn_compliance="yes")  # type: ignore[arg-type]


#: An uncalibrated rig as issue 9's evaluation draws it (KinematicConfig's wrench): the
#: pose displaced along the force estimate by 0.24 mm/N (0.06 rad/(N·m)), a push of
#: 1.9 N varying 45 % at 0.3 Hz, μ 0.18 on the slide, 4.8° of rocking.
_GEOMETRY = Geometry(
    peg_width=0.01237, peg_length=0.05311, table_slope=-0.02022, table_offset=-0.08262,
    hole_corner_x=0.056, hole_corner_y=-0.02022 * 0.056 - 0.08262, hole_right_wall=0.08404,
    hole_depth=0.02462,
)  # fmt: skip
_RIG = KinematicConfig(
    geometry=_GEOMETRY, seed=6, contact_force=1.9, rock_amplitude=math.radians(4.8),
    slide_tilt=math.radians(30.0), push_variation=0.45, push_hz=0.3, friction=0.18,
    compliance=2.4e-4, angular_compliance=0.06, pos_noise=2e-5,
)  # fmt: skip


def _entered(cfg: SegmenterConfig, seed: int) -> tuple[list[int], Segmenter]:
    seg = Segmenter(config=cfg, details=False)
    trial = replace(_RIG, seed=seed)
    entered = [e.subtask for s in kinematic_trial(trial).samples for e in seg.step(s)
               if e.kind == "enter"]  # fmt: skip
    return entered, seg


_SEEDS = range(12)


def test_learned_compliance_carries_an_uncalibrated_trial_to_release() -> None:
    """Uncorrected, the seat's and complete's residual tests see the deflection's variation
    (~0.5 mm RMS against a 0.5 mm tolerance): the seat is entered late (≥ 10 samples in 10
    of these 12 trials) and, without the known-contacts overlap (``known_overlap = 0``),
    complete is missed in every one; corrected by what the refit learned on the slide,
    every subtask is entered, the seat within 2 samples of the truth in 11 of 12 (seed 6:
    12 samples late, its live anchored peg width 1.7 mm off), and the learned compliances
    are within 10 % of the rig's in all 12."""
    late = near = 0
    for seed in _SEEDS:
        plain, seg_plain = _entered(SegmenterConfig(learn_compliance=False), seed)
        learned, seg = _entered(SegmenterConfig(), seed)
        strict, _ = _entered(SegmenterConfig(learn_compliance=False, known_overlap=0), seed)
        truth = kinematic_trial(replace(_RIG, seed=seed)).intervals()[5][0][0]

        def seat(s: Segmenter) -> int:
            return next(iv.start_ns for iv in s.intervals() if iv.subtask == 5)

        assert 6 not in strict, seed
        assert learned == ALL, seed
        late += seat(seg_plain) - truth >= 10 * 20_000_000
        near += abs(seat(seg) - truth) <= 2 * 20_000_000
        c, ct = seg._input.correction
        assert seg.live_correction == {"arm_compliance": c, "arm_angular_compliance": ct}
        assert c == pytest.approx(_RIG.compliance, rel=0.1), seed
        assert ct == pytest.approx(_RIG.angular_compliance, rel=0.1), seed
    assert late >= 9 and near >= 11, (late, near)


def test_nothing_learned_under_a_constant_push_or_with_a_calibration() -> None:
    """No refit, nothing learned: a constant push (the kinematic default), and a given
    arm stiffness (the correction stays the configured one)."""
    _, seg = _entered(SegmenterConfig(), _RIG.seed)
    assert seg._anchor is not None and seg._anchor.learned is not None
    const = Segmenter(details=False)
    for s in kinematic_trial(KinematicConfig(seed=0)).samples:
        const.step(s)
    assert const._anchor is not None and const._anchor.learned is None
    assert const._input.correction == (0.0, 0.0) and const.live_correction == {}
    cal = Segmenter(config=SegmenterConfig(arm_stiffness_n_per_m=4000.0), details=False)
    for s in kinematic_trial(_RIG).samples:
        cal.step(s)
    assert cal._input.correction == (1.0 / 4000.0, 0.0)


def test_asking_for_the_estimates_changes_nothing() -> None:
    """A service asks for the estimates after every change, an offline run at the end:
    reading the accumulators (which folds their pending rows) works on copies, so both
    decide the same and end with the same bits — here through a refit and a learned
    correction, which amplified a fold schedule's last bits to 3e-9 of the estimates."""
    samples = kinematic_trial(_RIG).samples

    def run(poll: bool) -> tuple[dict, list]:
        seg = Segmenter(details=False)
        for s in samples:
            if seg.update(s).estimates_changed and poll:
                seg.estimates()
        return seg.estimates().to_dict(), [iv.to_dict() for iv in seg.intervals()]

    assert run(True) == run(False)


def test_only_a_plausible_compliance_is_learned() -> None:
    """A negative estimate is noise about 0 and learned as 0; one beyond the prior's mean
    + 4 std (0.83 mm/N) is not learned at all (the correction lasts the stream)."""
    from propid.core.ident.anchor import Anchor
    from propid.core.ident.refine import RefineConfig
    from propid.core.model.task import load_task

    a = Anchor(load_task(None), 3, refine=RefineConfig())
    ok = a._plausible_compliance
    assert ok({"arm_compliance": 2e-4, "arm_angular_compliance": 0.05}) == (2e-4, 0.05)
    assert ok({"arm_compliance": -1e-6, "arm_angular_compliance": -3e-4}) == (0.0, 0.0)
    assert ok({"arm_compliance": 0.9e-3, "arm_angular_compliance": 0.05}) is None
    assert ok({"arm_compliance": 2e-4, "arm_angular_compliance": 0.3}) is None

"""The joint refinement's values substituted into later subtasks' tests (core/ident/anchor.py):
when it runs, what it takes, and that the segmenter's own recorder is the refinement's."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from test_refine import GEOMETRY  # tests/core/test_refine.py

from propid.core.ident.anchor import Anchor, Block, joint_values, solve_blocks
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.estimator import LSAccumulator
from propid.core.ident.refine import RefineConfig
from propid.core.ident.refiner import Refiner
from propid.core.ident.segmenter import Segmenter
from propid.core.model.task import load_task
from propid.core.sim.kinematic import KinematicConfig, kinematic_trial
from propid.core.sim.trial import TrialConfig, run_trial
from propid.core.stream.decimate import Decimator


def _samples(cfg: TrialConfig) -> tuple[list, dict[str, float]]:
    dec = Decimator()
    samples, geometry = [], None
    for raw, truth in run_trial(cfg):
        samples.extend(dec.update(raw))
        geometry = truth.geometry
    assert geometry is not None
    return samples, geometry.as_properties()


def _uncalibrated(seed: int, c: float) -> TrialConfig:
    """A trial on an arm of compliance ``c`` (m/N) nobody gave the segmenter, push varying."""
    base = TrialConfig()
    return TrialConfig(
        seed=seed,
        randomise=True,
        arm=replace(base.arm, stiffness=1.0 / c, angular_stiffness=1.0 / (250.0 * c)),
        operator=replace(base.operator, push_variation=(0.2, 0.5)),
    )


def test_due_after_three_estimating_subtasks() -> None:
    task = load_task(None)
    a = Anchor(task, after=3)
    names = [s.name for s in task.subtasks]
    due = [names[i] for i in range(len(names) + 1) if a.due(i)]
    assert due == ["seat", "complete"]  # slide, insert_one, insert_two estimate first
    assert not Anchor(task, after=0).due(4)


def test_the_refit_is_due_from_the_slide_on_and_its_current_values_go_ahead() -> None:
    """With the compliance unknown the refit runs from the first estimating subtask on: the
    current subtask's refitted values are for the next subtask's tests only (``ahead``),
    kept once a later subtask is entered and dropped on a retry."""
    from test_refine_compliance import CT, EXACT, C, _deflected  # tests/core/

    task = load_task(None)
    names = [s.name for s in task.subtasks]
    a = Anchor(task, after=3, refine=EXACT)
    assert [names[i] for i in range(len(names)) if a.due(i, refit=True)] == [
        "insert_one", "insert_two", "seat", "complete",
    ]  # fmt: skip
    assert [names[i] for i in range(len(names)) if a.due(i)] == ["seat", "complete"]
    assert (
        Anchor(task, after=3, refine=replace(EXACT, compliance=C, angular_compliance=CT)).refine
        is None
    )
    rows = _deflected(True)
    slide = {c: d for c, d in rows.items() if c.value == "corner_on_table"}
    ((table, d),) = slide.items()
    acc = LSAccumulator(4)  # the slide's own rows, as the segmenter accumulates them
    for x, y, cos, sin, *_ in d:
        acc.add((x, 1.0, -sin, -cos), y)
    accs = {(task.subtasks[1].index, table): [acc]}
    assert a.solve(2, 1, {}, lambda: slide) == {} and a.ahead == {}  # nothing determined
    assert a.solve(2, 1, accs, lambda: slide) == {}  # nothing before the slide to keep
    truth = GEOMETRY.as_properties()
    assert set(a.ahead) == {"table_slope", "table_offset", "peg_width", "peg_length"}
    for k, v in a.ahead.items():
        assert v == pytest.approx(truth[k], abs=1e-9), k
    assert (a.runs, a.refits, a.failures, a.values) == (2, 1, 1, {})
    a.entered(1)  # a retry: back to the slide
    assert a.ahead == {} and a.values == {}
    a.solve(2, 1, accs, lambda: slide)
    a.entered(2)  # insert_one entered: the slide's tests are over
    assert a.ahead == {} and set(a.values) == {"table_slope", "table_offset", "peg_width",
                                                "peg_length"}  # fmt: skip
    constant = {c: d for c, d in _deflected(False).items() if c.value == "corner_on_table"}
    b = Anchor(task, after=3, refine=EXACT)
    assert b.solve(2, 1, accs, lambda: constant) == {} and b.refits == 0 and b.ahead == {}


def test_nothing_to_solve_is_counted_and_anchors_nothing() -> None:
    task = load_task(None)
    a = Anchor(task, after=3)
    assert a.solve(5, 4, {}) == {}
    assert (a.runs, a.failures, a.values) == (1, 1, {})


def test_a_joint_solve_that_describes_no_peg_leaves_the_values_before(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Rig seed 220 of bench/accuracy.py: the solve before complete's test gave a peg
    width of −1.5 mm (its refit refused as unphysical, the joint solve taken instead), and
    complete was never found. A solve no peg and hole have anchors nothing now."""
    import propid.core.ident.anchor as anchor_mod

    good = GEOMETRY.as_properties()
    a = Anchor(load_task(None), after=3)
    monkeypatch.setattr(anchor_mod, "joint_values", lambda *_args, **_kw: dict(good))
    assert a.solve(5, 4, {}) != {} and a.values["peg_width"] == good["peg_width"]
    bad = {**good, "peg_width": -1.5e-3}
    monkeypatch.setattr(anchor_mod, "joint_values", lambda *_args, **_kw: dict(bad))
    assert a.solve(5, 4, {}) == {}
    assert a.values["peg_width"] == good["peg_width"] and a.failures == 1 and a.ahead == {}


def test_a_recorder_only_for_a_refinement_or_the_refit() -> None:
    assert Segmenter().refiner is not None  # the refit reads the recorded rows
    for cfg in (
        SegmenterConfig(anchor_refit=False),  # the joint solve reads the accumulators
        SegmenterConfig(anchor_after=0),  # the paper's chained substitution
        SegmenterConfig(arm_stiffness_n_per_m=5e3),  # the samples are corrected
    ):
        assert Segmenter(config=cfg).refiner is None, cfg
    seg = Segmenter(config=SegmenterConfig(anchor_after=0), refine=RefineConfig())
    assert seg.refiner is not None


def test_exact_chain_solves_jointly_to_the_truth() -> None:
    """Exact kinematic data: every contact's rows satisfy its constraint, so the joint
    least squares has zero residual and gives the true properties to 1e-9; with the slide's
    rows perturbed toward a wrong L the later contacts' rows pull it back."""
    tr = kinematic_trial(KinematicConfig(seed=2, noise=False))
    seg = Segmenter(config=SegmenterConfig(fast_path=False), details=False)
    for s in tr.samples:
        seg.step(s)
    truth = tr.geometry.as_properties()
    got = joint_values(seg.task.subtasks, seg._store.accumulators)
    for key in ("peg_width", "peg_length", "table_slope", "table_offset", "hole_corner_x",
                "hole_corner_y", "hole_right_wall", "hole_depth"):  # fmt: skip
        assert got[key] == pytest.approx(truth[key], abs=1e-9), key


def test_the_joint_solve_equals_weighted_batch_least_squares() -> None:
    """Contact 1 measures a (y1 = a + e); contact 2, substituting a, fits b in
    y2 = a·x + b + e. The chain takes a from contact 1 alone; the joint solve over the two
    accumulators equals the stacked batch least squares weighted by each contact's residual
    variance at the chained solution."""
    from types import SimpleNamespace

    from propid.core.ident.estimator import LSAccumulator

    rng = np.random.default_rng(0)
    x = np.linspace(-1.0, 1.0, 60)
    y1 = 1.0 + 0.05 * rng.standard_normal(40)
    y2 = 1.3 * x + 0.4 + 0.02 * rng.standard_normal(60)
    first = LSAccumulator(1)
    for v in y1:
        first.add((1.0,), float(v))
    a0 = float(np.mean(y1))
    second = LSAccumulator(1, (a0,))
    for xi, v in zip(x, y2, strict=True):  # τ = y2 − a·x, ∂τ/∂a = −x
        second.add((1.0,), float(v - a0 * xi), (-float(xi),))
    spec = SimpleNamespace(estimates=())
    m1 = SimpleNamespace(needs=(), estimates=("a",), to_props=lambda th, q: (th[0],))
    m2 = SimpleNamespace(needs=("a",), estimates=("b",), to_props=lambda th, q: (th[0],))
    got = solve_blocks([Block(spec, m1, first), Block(spec, m2, second)])
    w1 = 1.0 / np.sqrt(np.sum((y1 - a0) ** 2) / 39)
    b0 = float(np.mean(y2 - a0 * x))
    w2 = 1.0 / np.sqrt(np.sum((y2 - a0 * x - b0) ** 2) / 59)
    design = np.vstack((np.column_stack((np.ones(40), np.zeros(40))) * w1,
                        np.column_stack((x, np.ones(60))) * w2))  # fmt: skip
    batch, *_ = np.linalg.lstsq(design, np.concatenate((y1 * w1, y2 * w2)), rcond=None)
    assert got["a"] == pytest.approx(batch[0], abs=1e-9)
    assert got["b"] == pytest.approx(batch[1], abs=1e-9)
    assert abs(got["a"] - a0) > 1e-3  # the second contact's rows moved a


@pytest.mark.slow
def test_the_segmenters_recorder_is_the_refinements() -> None:
    """The segmenter's own recorder holds what an outside Refiner fed its states holds:
    the same refinement, bit for bit."""
    samples, _ = _samples(TrialConfig(seed=3, randomise=True))
    rc = RefineConfig()
    seg = Segmenter(details=False, refine=rc)
    outside = Refiner(seg.task, rc)
    for s in samples:
        outside.update(s, seg.update(s))
    assert seg.refiner is not None and len(seg.refiner) == len(outside)
    mine, theirs = seg.refiner.result(seg.intervals()), outside.result(seg.intervals())
    assert mine.ok and mine.estimates == theirs.estimates


@pytest.mark.slow
def test_anchoring_finds_complete_on_an_uncalibrated_arm() -> None:
    """0.2 mm/N of compliance not given: the chained L and B carry correlated errors that the
    complete test (upright peg) cannot absorb; the joint solve's values let it pass, and the
    refit with the compliance unknown (from the slide on) brings them to about 0.1 mm."""
    samples, truth = _samples(_uncalibrated(seed=1, c=2.0e-4))

    def run(after: int, refit: bool) -> tuple[Segmenter, list[int]]:
        cfg = SegmenterConfig(anchor_after=after, anchor_refit=refit)
        seg = Segmenter(config=cfg, details=False)
        entered = [e.subtask for s in samples for e in seg.step(s) if e.kind == "enter"]
        return seg, entered

    chained, entered_chained = run(0, False)
    joint, entered_joint = run(3, False)
    refitted, entered = run(3, True)
    assert entered == entered_joint == [2, 3, 4, 5, 6, 7]
    assert 6 not in entered_chained  # the paper's chained substitution misses complete here
    assert joint._anchor is not None and joint._anchor.refits == 0
    a = refitted._anchor
    assert a is not None and a.refits == a.runs == 4  # building ins1, ins2, seat, complete
    est = chained.estimates().to_dict()
    for key in ("peg_width", "peg_length", "table_offset", "hole_right_wall"):
        off_chained = abs(est[key]["value"] - truth[key])
        off_joint = abs(joint._store.anchored[key] - truth[key])
        off_refit = abs(refitted._store.anchored[key] - truth[key])
        # the joint solve has no compliance in it: 0.4–0.65 mm off, against 1.35–1.7 mm
        assert off_chained > 2.0 * off_joint, key
        assert off_refit < 2.0e-4 and off_joint > 2.0 * off_refit, key  # 0.08–0.12 mm
    assert math.isfinite(refitted.estimates().to_dict()["hole_depth"]["value"])


def test_no_refit_where_the_force_does_not_vary() -> None:
    """A constant push (the kinematic trial's 1 N with 3 % noise): a deflection c·F that
    does not vary is a constant offset the geometry absorbs, so the anchoring does not
    refit (and gives the joint solve's values)."""
    samples = kinematic_trial(KinematicConfig(seed=0)).samples
    seg = Segmenter(details=False)
    plain = Segmenter(config=SegmenterConfig(anchor_refit=False), details=False)
    for s in samples:
        seg.step(s)
        plain.step(s)
    assert seg._anchor is not None and seg._anchor.runs >= 1
    assert seg._anchor.refits == 0
    assert seg._store.anchored == plain._store.anchored
    assert seg.estimates().to_dict() == plain.estimates().to_dict()


def test_a_refit_that_describes_no_peg_is_not_used() -> None:
    """A local minimum of the refit (seen with the seat's lowest-corner rows: a peg width of
    −0.3 mm) is refused, as the plausibility gate refuses such a window."""
    from propid.core.ident.anchor import physical

    good = GEOMETRY.as_properties()
    assert physical(good, 3e-3)
    assert not physical({**good, "peg_width": -3e-4}, 3e-3)
    assert not physical({**good, "peg_length": 0.0}, 3e-3)
    assert not physical({**good, "hole_corner_y": good["hole_corner_y"] + 5e-3}, 3e-3)
    assert not physical({**good, "hole_depth": good["peg_length"] * 1.1}, 3e-3)
    assert physical({}, 3e-3)  # nothing to contradict


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 3, 4])
def test_an_uncalibrated_arm_on_wide_geometry_reaches_every_subtask(seed: int) -> None:
    """The kinds of rig an independent evaluation draws (w 8–20 mm, L 40–70 mm, hole
    1.6–2.4 w wide, 0.3–0.8 L deep; core/sim/trial.py ``wide_geometry``) on an arm of
    0.2 mm/N nobody gave the segmenter: every subtask is entered and every final estimate
    holds the truth within 3 std."""
    from propid.core.ident.refine import final_estimates
    from propid.core.sim.trial import wide_geometry

    cfg = replace(
        _uncalibrated(seed=seed, c=2.0e-4),
        randomise=False,
        geometry=wide_geometry(np.random.default_rng([seed, 77])),
    )
    samples, truth = _samples(cfg)
    seg = Segmenter(details=False)
    entered = {e.subtask for s in samples for e in seg.step(s) if e.kind == "enter"}
    assert entered >= {2, 3, 4, 5, 6, 7}
    assert seg.refiner is not None
    final = final_estimates(seg.estimates().to_dict(), seg.refiner.result(seg.intervals()))
    for key, t in truth.items():
        assert abs(final[key]["value"] - t) <= 3.0 * final[key]["std"], key


def test_the_refit_takes_each_contacts_latest_rows_only(monkeypatch: pytest.MonkeyPatch) -> None:
    """A minutes-long contact does not stall the live state: the refit fits the latest
    ``MAX_REFIT_ROWS`` rows of each contact."""
    from test_refine_compliance import EXACT, _deflected  # tests/core/

    import propid.core.ident.anchor as anchor_mod

    seen: list[dict[str, int]] = []

    def fake(data, config, start):  # noqa: ANN001, ANN202  (records what it was given)
        seen.append({c.value: len(d) for c, d in data.items()})
        return None

    monkeypatch.setattr(anchor_mod, "fit_values", fake)
    rows = {c: np.vstack([d] * 20) for c, d in _deflected(True).items()}
    a = Anchor(load_task(None), after=3, refine=EXACT)
    a._refit(rows, {}, {"peg_width"})
    (got,) = seen
    assert max(len(d) for d in rows.values()) > anchor_mod.MAX_REFIT_ROWS
    assert got == {c.value: min(len(d), anchor_mod.MAX_REFIT_ROWS) for c, d in rows.items()}

"""The joint refinement's values substituted into later subtasks' tests (core/ident/anchor.py):
when it runs, what it takes, and that the segmenter's own recorder is the refinement's."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest

from propid.core.ident.anchor import Anchor
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.refine import RefineConfig
from propid.core.ident.refiner import Refiner
from propid.core.ident.segmenter import Segmenter
from propid.core.model.task import load_task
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
    a = Anchor(task, Refiner(task), after=3)
    names = [s.name for s in task.subtasks]
    due = [names[i] for i in range(len(names) + 1) if a.due(i)]
    assert due == ["seat", "complete"]  # slide, insert_one, insert_two estimate first
    assert not Anchor(task, Refiner(task), after=0).due(4)


def test_a_failed_refinement_is_counted_and_anchors_nothing() -> None:
    task = load_task(None)
    a = Anchor(task, Refiner(task), after=3)
    assert a.refine(4, []) == {}
    assert (a.runs, a.failures, a.values) == (1, 1, {})


def test_no_recorder_without_anchoring_or_refinement() -> None:
    assert Segmenter(config=SegmenterConfig(anchor_after=0)).refiner is None
    assert (
        Segmenter(config=SegmenterConfig(anchor_after=0), refine=RefineConfig()).refiner is not None
    )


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
    complete test (upright peg) cannot absorb; the refinement's values let it pass."""
    samples, truth = _samples(_uncalibrated(seed=1, c=2.0e-4))

    def run(after: int) -> tuple[Segmenter, list[int]]:
        seg = Segmenter(config=SegmenterConfig(anchor_after=after), details=False)
        entered = [e.subtask for s in samples for e in seg.step(s) if e.kind == "enter"]
        return seg, entered

    chained, entered_chained = run(0)
    anchored, entered = run(3)
    assert entered == [2, 3, 4, 5, 6, 7]
    assert 6 not in entered_chained  # the paper's chained substitution misses complete here
    values = anchored._store.anchored
    for key in ("peg_width", "peg_length", "table_offset", "hole_right_wall"):
        assert abs(values[key] - truth[key]) < 1.0e-4, key
    est = chained.estimates().to_dict()
    assert abs(est["peg_length"]["value"] - truth["peg_length"]) > 5.0 * abs(
        values["peg_length"] - truth["peg_length"]
    )
    assert math.isfinite(anchored.estimates().to_dict()["hole_depth"]["value"])

"""The stepped trial: block API, determinism, operator behaviour seen in the raw stream."""

from __future__ import annotations

import numpy as np
import pytest

from propid.core.errors import ConfigError
from propid.core.model.properties import REFERENCE_GEOMETRY, Geometry
from propid.core.sim.operator import OperatorConfig
from propid.core.sim.trial import SimulatedTrial, TrialConfig, decimate_simple, run_trial
from propid.core.sim.truth import subtasks_in_order
from propid.core.stream.raw import CONTROL_PERIOD_NS, RAW_FIELDS, RawBlock, TruthBlock


def _concat(blocks: list[tuple[RawBlock, TruthBlock]]) -> dict[str, np.ndarray]:
    out = {k: np.concatenate([r.columns[k] for r, _ in blocks]) for k in RAW_FIELDS}
    out["switch"] = np.concatenate([r.switch for r, _ in blocks])
    out["subtask"] = np.concatenate([t.subtask for _, t in blocks])
    out["contacts"] = np.concatenate([t.contacts for _, t in blocks])
    return out


@pytest.fixture(scope="module")
def trial_blocks() -> list[tuple[RawBlock, TruthBlock]]:
    """One whole reference-geometry trial with a slip and a retry (seed 0)."""
    blocks = list(run_trial(TrialConfig(seed=0, operator=OperatorConfig(slip_probability=1.0))))
    return blocks


def test_blocks_are_contiguous(trial_blocks: list[tuple[RawBlock, TruthBlock]]) -> None:
    for i, (raw, truth) in enumerate(trial_blocks):
        assert raw.seq == truth.seq == i
        assert raw.stamp_ns == truth.stamp_ns == i * 100 * CONTROL_PERIOD_NS
        assert raw.n == truth.n == 100
        assert set(raw.columns) == set(RAW_FIELDS)
        assert all(c.dtype == np.float64 and c.shape == (100,) for c in raw.columns.values())
        assert truth.geometry == REFERENCE_GEOMETRY


def test_done_and_completed() -> None:
    t = SimulatedTrial(TrialConfig(seed=2, max_seconds=0.5))
    while not t.done:
        t.run_block(1000)
    assert t.steps == 5000 and not t.completed


def test_trial_passes_through_the_subtasks(trial_blocks: list) -> None:
    s = _concat(trial_blocks)
    assert subtasks_in_order(s["subtask"])
    runs = [int(x) for i, x in enumerate(s["subtask"]) if i == 0 or s["subtask"][i - 1] != x]
    assert runs == [1, 2, 3, 2, 3, 4, 5, 6, 7]  # slip_probability=1: one retry
    # each subtask long enough for 30-sample windows at 50 Hz (0.6 s), slide ≥ 2 s
    dur = {k: np.count_nonzero(s["subtask"] == k) / 1e4 for k in range(1, 8)}
    assert dur[2] >= 2.0 and min(dur.values()) >= 1.0, dur


def test_force_estimate_sign(trial_blocks: list) -> None:
    s = _concat(trial_blocks)
    carry = s["fy"][s["subtask"] == 1]
    slide = s["fy"][s["subtask"] == 2]
    assert np.percentile(np.abs(carry), 95) < 0.2  # free motion: no force
    assert np.median(slide) < -0.2  # pushing down on the table


def test_switch_pressed_late_after_each_change(trial_blocks: list) -> None:
    s = _concat(trial_blocks)
    lab, sw = s["subtask"], s["switch"]
    changes = np.flatnonzero(np.diff(lab)) + 1
    presses = np.flatnonzero(np.diff(sw.astype(np.int8)) == 1) + 1
    assert len(presses) == len(changes)
    delays = (presses - changes) / 1e4
    assert np.all(delays >= 0.15) and np.all(delays <= 0.4 + 0.15), delays


def test_same_seed_bit_identical_and_other_seed_differs() -> None:
    def stream(seed: int) -> dict[str, np.ndarray]:
        t = SimulatedTrial(TrialConfig(seed=seed, randomise=True))
        return _concat([t.run_block(1000) for _ in range(30)])

    a, b, c = stream(7), stream(7), stream(8)
    for k in a:
        assert a[k].tobytes() == b[k].tobytes(), k
    assert a["remote_x"].tobytes() != c["remote_x"].tobytes()


def test_reset_restarts_identically() -> None:
    t = SimulatedTrial(TrialConfig(seed=3))
    first = t.run_block(5000)[0].columns["fy"].copy()
    t.reset()
    assert t.steps == 0 and t.seq == 0
    raw = t.run_block(5000)[0]
    assert raw.seq == 0 and raw.columns["fy"].tobytes() == first.tobytes()


def test_randomised_geometry_is_within_ranges_and_seeded() -> None:
    g1 = SimulatedTrial(TrialConfig(seed=11, randomise=True)).geometry
    g2 = SimulatedTrial(TrialConfig(seed=11, randomise=True)).geometry
    assert g1 == g2 != REFERENCE_GEOMETRY
    assert abs(g1.table_slope) <= 0.05
    assert abs(g1.hole_width - REFERENCE_GEOMETRY.hole_width) <= 0.002 + 1e-12
    assert g1.hole_corner_y == pytest.approx(g1.table_slope * g1.hole_corner_x + g1.table_offset)
    assert SimulatedTrial(TrialConfig(seed=11)).geometry == REFERENCE_GEOMETRY


def test_wide_geometry_is_within_its_ranges_seeded_and_insertable() -> None:
    import math

    from propid.core.sim.plan import seat_angle
    from propid.core.sim.trial import WIDE_RANGES, wide_geometry

    gs = [wide_geometry(np.random.default_rng([k, 77])) for k in range(40)]
    assert gs[3] == wide_geometry(np.random.default_rng([3, 77])) != gs[4]
    r = WIDE_RANGES
    for g in gs:
        assert r["peg_width"][0] <= g.peg_width <= r["peg_width"][1]
        assert r["peg_length"][0] <= g.peg_length <= r["peg_length"][1]
        lo, hi = r["hole_width_per_peg_width"]
        assert lo * g.peg_width <= g.hole_width + 1e-12 and g.hole_width <= hi * g.peg_width + 1e-12
        lo, hi = r["hole_depth_per_peg_length"]
        assert lo * g.peg_length <= g.hole_depth <= hi * g.peg_length
        assert g.hole_corner_y == pytest.approx(g.table_slope * g.hole_corner_x + g.table_offset)
        assert math.radians(15.0) <= seat_angle(g) <= math.radians(45.0)
        TrialConfig(geometry=g)  # a geometry the operator's plan accepts
    assert max(g.peg_width for g in gs) - min(g.peg_width for g in gs) > 0.008


def test_decimate_simple(trial_blocks: list) -> None:
    samples = decimate_simple(trial_blocks[:40])  # 4000 steps → 20 samples at 50 Hz
    assert len(samples) == 20
    assert np.all(np.diff([s.stamp_ns for s in samples]) == 20_000_000)
    x = np.concatenate([r.columns["remote_x"] for r, _ in trial_blocks[:2]])
    assert samples[0].x == pytest.approx(x[:200].mean(), abs=0.0)
    assert all(s.is_finite() for s in samples)
    assert decimate_simple([]) == []


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"seed": -1}, "trial.seed"),
        ({"geometry": Geometry(hole_corner_y=-0.07)}, "trial.geometry.hole_corner_y"),
        ({"max_seconds": 0}, "trial.max_seconds"),
        ({"geometry": Geometry(hole_depth=0.002)}, "trial.geometry"),
    ],
)
def test_bad_trial_config(kwargs: dict, key: str) -> None:
    with pytest.raises(ConfigError) as e:
        TrialConfig(**kwargs)
    assert e.value.key == key


def test_bad_operator_config() -> None:
    with pytest.raises(ConfigError) as e:
        OperatorConfig(tilt_deg=(30.0, 20.0))
    assert e.value.key == "operator.tilt_deg"

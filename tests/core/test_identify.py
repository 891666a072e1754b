"""Offline identify(): exact data recovers every parameter to 1e-9; noisy data within 3
reported std; the reference geometry with PHANToM-class noise within 0.5 mm / 0.005."""

from __future__ import annotations

import json

import pytest

from propid.core.ident.identify import identify
from propid.core.model.properties import LENGTH_KEYS, PROPERTY_KEYS, Geometry
from propid.core.sim.kinematic import KinematicConfig, kinematic_stream, kinematic_trial

SLOPED = Geometry(table_slope=0.05, hole_corner_y=0.05 * 0.053 - 0.080)


@pytest.mark.parametrize("geometry", [Geometry(), SLOPED])
def test_exact_data_recovers_every_property_to_1e_9(geometry: Geometry) -> None:
    tr = kinematic_trial(KinematicConfig(noise=False, geometry=geometry))
    res = identify(tr.samples)
    truth = geometry.as_properties()
    assert set(res.estimates) == set(PROPERTY_KEYS)
    for k, e in res.estimates.items():
        assert e["value"] == pytest.approx(truth[k], abs=1e-9), k


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
@pytest.mark.parametrize("geometry", [Geometry(), SLOPED])
def test_noisy_data_within_three_reported_std(seed: int, geometry: Geometry) -> None:
    tr = kinematic_trial(KinematicConfig(seed=seed, geometry=geometry))
    res = identify(tr.samples)
    truth = geometry.as_properties()
    assert set(res.estimates) == set(PROPERTY_KEYS)
    for k, e in res.estimates.items():
        assert e["std"] > 0
        assert abs(e["value"] - truth[k]) <= 3 * e["std"], (k, e, truth[k])


def test_reference_geometry_accuracy_with_phantom_noise() -> None:
    """docs/model.md reference rig; prints each error (mm, slope unitless)."""
    worst: dict[str, float] = {}
    for seed in range(5):
        tr = kinematic_trial(KinematicConfig(seed=seed))
        res = identify(tr.samples)
        truth = tr.geometry.as_properties()
        for k, e in res.estimates.items():
            worst[k] = max(worst.get(k, 0.0), abs(e["value"] - truth[k]))
    for k in PROPERTY_KEYS:
        unit = "mm" if k in LENGTH_KEYS else ""
        scale = 1e3 if k in LENGTH_KEYS else 1.0
        print(f"{k:16s} max |error| over 5 seeds: {worst[k] * scale:.5f} {unit}")
        assert worst[k] <= (0.0005 if k in LENGTH_KEYS else 0.005), k


def test_result_shape_intervals_states_and_json() -> None:
    tr = kinematic_trial(KinematicConfig(seed=11, retry=True))
    res = identify(iter(tr.samples), keep_states=True)
    assert res.states is not None and len(res.states) == len(tr.samples) == res.n_samples
    assert [i.subtask for i in res.intervals] == [1, 2, 3, 1, 2, 3, 4, 5, 6, 7]
    assert res.interval_of(7)[0][1] is None  # the last one is still open
    starts = [i.start_ns for i in res.intervals]
    assert starts == sorted(starts)
    d = res.to_dict()
    json.dumps(d, allow_nan=False)
    assert set(d) == {"estimates", "intervals", "events", "n_samples", "bad_input"}
    assert identify(tr.samples).states is None


def test_long_stream_of_cycles() -> None:
    res = identify(kinematic_stream(4, seed=20))
    truth = Geometry().as_properties()
    assert [i.subtask for i in res.intervals].count(7) == 4
    for k, e in res.estimates.items():
        assert e["attempts"] == 4, k
        assert abs(e["value"] - truth[k]) <= 3 * e["std"], k


def test_fast_path_makes_the_same_decisions_as_update() -> None:
    tr = kinematic_trial(KinematicConfig(seed=12, retry=True))
    fast = identify(tr.samples)
    full = identify(tr.samples, keep_states=True)
    assert fast.estimates == full.estimates
    assert fast.events == full.events
    assert [i.to_dict() for i in fast.intervals] == [i.to_dict() for i in full.intervals]

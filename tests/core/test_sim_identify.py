"""End to end in core: a simulated reference trial, decimated simply to 50 Hz, identified by
the segmenter (propid.core.ident.identify) recovers the geometry within 1 mm (slope within 0.01)."""

from __future__ import annotations

import pytest

from propid.core.model.properties import LENGTH_KEYS, REFERENCE_GEOMETRY
from propid.core.sim.operator import OperatorConfig
from propid.core.sim.trial import TrialConfig, decimate_simple, run_trial

identify_mod = pytest.importorskip("propid.core.ident.identify")

# Seed 1, no slip (see the note in the H2 report for the spread over seeds and slips).
CONFIG = TrialConfig(seed=1, operator=OperatorConfig(slip_probability=0.0))


def test_identify_recovers_reference_geometry() -> None:
    samples = decimate_simple(run_trial(CONFIG))
    result = identify_mod.identify(samples)
    est = result.estimates
    truth = REFERENCE_GEOMETRY.as_properties()
    errors = {
        k: est[k]["value"] - truth[k] for k in truth if est.get(k, {}).get("value") is not None
    }
    print({k: round(v * (1 if k == "table_slope" else 1e3), 3) for k, v in errors.items()})
    assert set(errors) == set(truth), f"not estimated: {set(truth) - set(errors)}"
    assert abs(errors["table_slope"]) <= 0.01
    for k in LENGTH_KEYS:
        assert abs(errors[k]) <= 1e-3, (k, errors[k])

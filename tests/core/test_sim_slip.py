"""Regression on simulated slip trials (issue 5): the operator slips into the hole, backs out
and re-slides in a straight line. The straight retry slide passes the windows' consistency
test but does not determine w and L; it must never decide the slide estimate (before the
fix: errors of metres). Seeds 3 and 39 slip (39's straight slide has cond ≈ 9·10⁴, between
the window bound and the attempt bound). Each trial costs ~2 s."""

from __future__ import annotations

import pytest
from propid.core.decimate import Decimator
from propid.core.identify import identify
from propid.core.properties import LENGTH_KEYS, PROPERTY_KEYS
from propid.core.sim.trial import TrialConfig, run_trial


def _trial(seed: int) -> tuple[list, dict[str, float], list[int]]:
    dec = Decimator()
    samples: list = []
    labels: list[int] = []
    geometry = None
    for raw, truth in run_trial(TrialConfig(seed=seed, randomise=True)):
        samples.extend(dec.update(raw))
        labels.extend(int(v) for v in truth.subtask[::200])
        geometry = truth.geometry
    assert geometry is not None
    return samples, geometry.as_properties(), labels


@pytest.mark.parametrize("seed", [3, 39])
def test_slip_trial_identifies_every_property(seed: int) -> None:
    samples, truth, labels = _trial(seed)
    # the truth shows the slip: subtask 3 (tipped in), back to the slide, then on
    first3 = labels.index(3)
    assert 2 in labels[first3:], "seed no longer slips; pick another"
    res = identify(samples)
    assert any(e.kind == "retry" for e in res.events)
    est = res.estimates
    for k in PROPERTY_KEYS:
        assert est.get(k, {}).get("value") is not None, f"{k} not identified"
    err = {k: est[k]["value"] - truth[k] for k in PROPERTY_KEYS}
    print({k: round(v * (1 if k == "table_slope" else 1e3), 3) for k, v in err.items()})
    assert abs(err["table_slope"]) <= 0.003
    for k in LENGTH_KEYS:
        assert abs(err[k]) <= 1e-3, (k, err[k])

"""Regressions on simulated trials (issue 5), default Decimator; ~2 s per trial.

Slip trials: the operator slips into the hole, backs out and re-slides in a straight line.
The straight retry slide passes the windows' consistency test but does not determine w and
L; it must never decide the slide estimate (before the fix: errors of metres). Seeds 3 and
39 slip (39's straight slide has cond ≈ 9·10⁴, between the window bound and the attempt
bound)."""

from __future__ import annotations

import pytest

from propid.core.ident.identify import identify
from propid.core.model.properties import LENGTH_KEYS, PROPERTY_KEYS
from propid.core.sim.trial import TrialConfig, run_trial
from propid.core.stream.decimate import Decimator

pytestmark = pytest.mark.slow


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


def test_tip_in_samples_stay_out_of_the_slide_estimate() -> None:
    """Seed 8 (no slip): as the peg tips into the hole the force drops, the gate holds the
    next hypothesis for a window and the transition is decided late; the last accepted slide
    window held a sample 2 mm off the table (the window's RMS test passes it). Before the
    run-end trim: peg_width off by 7.1 mm, table_offset by 8.1 mm."""
    samples, truth, _ = _trial(8)
    res = identify(samples)
    est = res.estimates
    # and all seven subtasks in order: complete (6) is recognised (the peg pushed past
    # flush pivots on the wall's top corner; before: never recognised in seeds 0-39)
    assert [iv.subtask for iv in res.intervals] == [1, 2, 3, 4, 5, 6, 7]
    for k in ("peg_width", "peg_length", "table_offset"):
        assert abs(est[k]["value"] - truth[k]) <= 1e-3, (k, est[k]["value"] - truth[k])
    assert abs(est["table_slope"]["value"] - truth["table_slope"]) <= 0.003


def test_force_drop_at_tip_in_is_not_a_retry() -> None:
    """Seed 37 (no slip): the force drops for more than ``liftoff_samples`` as the peg tips
    into the hole. Before the clearance check this was a lift-off (retry from the slide at
    sample 229); the peg is below the table, so it is not."""
    samples, _, labels = _trial(37)
    first3 = labels.index(3)
    assert 2 not in labels[first3:], "seed now slips; pick another"
    res = identify(samples)
    retries = [e for e in res.events if e.kind == "retry"]
    assert all(e.subtask >= 4 for e in retries), retries
    assert [iv.subtask for iv in res.intervals][:4] == [1, 2, 3, 4]

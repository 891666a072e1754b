"""core/scoring.py: exact answers on hand-made estimates, labels, presses and intervals."""

from __future__ import annotations

import math

import numpy as np

from propid.core.eval import scoring
from propid.core.ident.segmenter import Interval


def test_errors_coverage_identified() -> None:
    truth = {"peg_width": 0.0127, "table_slope": 0.0, "hole_depth": 0.025}
    est = {
        "peg_width": {"value": 0.0130, "std": 0.0002},
        "table_slope": {"value": 0.001, "std": 0.0001},
    }
    err = scoring.property_errors(est, truth)
    assert math.isclose(err["peg_width"], 0.0003) and math.isclose(err["table_slope"], 0.001)
    assert err["hole_depth"] is None
    cov = scoring.covered(est, truth)
    assert cov == {"peg_width": True, "table_slope": False, "hole_depth": None}
    assert not scoring.all_identified(est, truth)
    assert scoring.all_identified(est, ("peg_width", "table_slope"))
    assert scoring.covered(
        {"peg_width": {"value": 0.0127, "std": None}}, {"peg_width": 0.0127}
    ) == {"peg_width": False}


def test_median_p95_and_share() -> None:
    med, p95 = scoring.median_p95([-1.0, 2.0, 3.0, None, math.nan])  # type: ignore[list-item]
    assert med == 2.0 and math.isclose(p95, 2.9)
    assert all(math.isnan(v) for v in scoring.median_p95([]))
    assert scoring.share([True, False, None, True]) == 0.5


def test_label_runs_and_transitions() -> None:
    st = np.arange(10) * 100
    lab = [1, 1, 2, 2, 2, 3, 2, 2, 4, 4]
    runs = scoring.label_runs(st, lab)
    assert runs == [(1, 0, 200), (2, 200, 500), (3, 500, 600), (2, 600, 800), (4, 800, 1000)]
    assert scoring.transitions(runs) == [(200, 1, 2), (500, 2, 3), (600, 3, 2), (800, 2, 4)]


def test_switch_presses_and_runs() -> None:
    st = np.arange(8) * 10
    assert scoring.switch_presses(st, [1, 1, 0, 0, 1, 0, 1, 1]) == [0, 40, 60]
    truth = [(1, 0, 100), (2, 100, 300), (3, 300, 400)]
    assert scoring.switch_runs([150, 320], truth) == [(1, 0, 150), (2, 150, 320), (3, 320, 400)]
    # one press missing: the last subtask is never switched to
    assert scoring.switch_runs([150], truth) == [(1, 0, 150), (2, 150, 400)]


def test_boundary_delays_and_overlap() -> None:
    truth = [(1, 0, 100), (2, 100, 300), (3, 300, 400)]
    ivs = [Interval(1, "carry", 0, 110, 1), Interval(2, "slide", 110, 290, 1),
           Interval(3, "insert_one", 290, None, 1)]  # fmt: skip
    auto = scoring.interval_runs(ivs, 400)
    assert auto == [(1, 0, 110), (2, 110, 290), (3, 290, 400)]
    d = scoring.boundary_delays(truth, auto, [180, 330], max_lag_ns=1000)
    assert [(x.from_subtask, x.to_subtask) for x in d] == [(1, 2), (2, 3)]
    assert [x.auto_delay_ns for x in d] == [10, -10]
    assert [x.switch_delay_ns for x in d] == [80, 30]
    missed = scoring.boundary_delays(truth, auto[:2], [], max_lag_ns=1000)
    assert missed[1].auto_ns is None and missed[0].switch_ns is None
    assert math.isclose(scoring.overlap_share(truth, auto), 380 / 400)


def test_paper_table() -> None:
    err = scoring.paper_errors()
    assert math.isclose(err["peg_width"], 1.5) and math.isclose(err["hole_right_wall"], 2.7)
    assert set(err) == set(scoring.PAPER_TABLE1)

"""Boundary location in hindsight (core/boundary.py) and its use by the segmenter."""

from __future__ import annotations

import pytest

from propid.core.errors import ConfigError
from propid.core.ident.boundary import force_start, walk_back
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.identify import identify
from propid.core.sim.kinematic import PERIOD_NS, KinematicConfig, kinematic_trial


def test_walk_back_finds_the_start_of_the_run() -> None:
    ok = [False] * 5 + [True] * 10
    assert walk_back(lambda j: ok[j], 14, 0) == 5


def test_walk_back_tolerates_isolated_misses_but_not_a_run() -> None:
    #        0      1      2     3     4      5     6     7     8
    ok = [True, False, False, False, True, False, True, True, True]
    # one miss at 5 is absorbed; the three at 1..3 end the run: the boundary is 4
    assert walk_back(lambda j: ok[j], 8, 0, run=3) == 4
    # with run=1 the single miss at 5 already ends it
    assert walk_back(lambda j: ok[j], 8, 0, run=1) == 6


def test_walk_back_stops_at_the_oldest_allowed_sample() -> None:
    assert walk_back(lambda j: True, 9, 4) == 4
    assert walk_back(lambda j: False, 9, 4) == 9  # nothing passes: the newest


def test_force_start_walks_back_to_the_raw_crossing() -> None:
    fy = [0.0, 0.02, -0.01, -0.12, -0.19, -0.26, -0.31, -0.35]
    # the filtered gate switched at 6; the raw force was below -0.1 N from 3
    assert force_start(fy, 6, 0, -0.2, 0.5, on=True) == 3
    off = [-0.8, -0.8, -0.7, -0.02, 0.1, 0.05, 0.0]
    assert force_start(off, 5, 0, -0.2, 0.5, on=False) == 3
    assert force_start(fy, 6, 5, -0.2, 0.5, on=True) == 5  # not before ``oldest``


def _delays(samples, truth, cfg: SegmenterConfig) -> dict[int, int]:
    """Located start − true start (samples) of each subtask's first interval."""
    res = identify(samples, config=cfg)
    out = {}
    for iv in res.intervals[1:]:
        if iv.subtask not in out and iv.subtask in truth:
            out[iv.subtask] = round((iv.start_ns - truth[iv.subtask][0][0]) / PERIOD_NS)
    return out


@pytest.mark.parametrize("noise", [False, True])
def test_contact_boundaries_are_located_within_a_sample_or_two(noise: bool) -> None:
    tr = kinematic_trial(KinematicConfig(seed=1, noise=noise))
    truth = tr.intervals()
    located = _delays(tr.samples, truth, SegmenterConfig())
    decided = _delays(tr.samples, truth, SegmenterConfig(locate_sigma=0.0, locate_force=0.0))
    assert set(located) >= {2, 3, 4, 5, 6}
    # contact → contact (3..6): the junction sample satisfies both constraints, so one
    # sample early is exact; carry → slide by the raw force
    lim = 1 if not noise else 3
    for sub in (2, 3, 4, 5, 6):
        assert abs(located[sub]) <= lim, (sub, located, decided)
    # without location the boundaries are the first accepted windows' starts: far off
    assert max(abs(decided[s]) for s in (3, 4, 5, 6)) >= 7, decided


def test_location_does_not_change_the_exact_answer() -> None:
    """Exact data: every property is recovered to 1e-9 with boundary location on."""
    tr = kinematic_trial(KinematicConfig(seed=2, noise=False))
    res = identify(tr.samples)
    truth = tr.geometry.as_properties()
    for key, est in res.estimates.items():
        assert est is not None, key
        assert est["value"] == pytest.approx(truth[key], abs=1e-9), key


@pytest.mark.parametrize(
    ("key", "value"),
    [("locate_sigma", -1.0), ("locate_floor", float("nan")), ("locate_history", 10)],
)
def test_location_config_is_checked(key: str, value: float) -> None:
    with pytest.raises(ConfigError, match=f"segmenter.{key}"):
        SegmenterConfig(**{key: value})


def test_old_subtask_data_end_at_the_decided_boundary() -> None:
    """After an accepted transition the old subtask's samples count up to the next one's
    first window start (``data_end_ns``): after its located end, except where the next
    subtask only adds a contact (insert_one → insert_two), whose window may pass before."""
    tr = kinematic_trial(KinematicConfig(seed=1, noise=True))
    res = identify(tr.samples)
    closed = [iv for iv in res.intervals if iv.end_ns is not None]
    assert len(closed) >= 6
    later = 0
    for iv in closed:
        assert iv.data_end_ns is not None
        if iv.subtask != 3:
            assert iv.data_end_ns >= iv.end_ns, iv
        later += iv.data_end_ns > iv.end_ns
    assert later >= 3  # the decisions came windows after the located boundaries


def test_refinement_reads_intervals_without_data_end() -> None:
    """Intervals archived before boundary location (no ``data_end_ns``) end at ``end_ns``."""
    from propid.core.ident.refine import accepted_indices, data_end
    from propid.core.ident.segmenter import Interval

    assert data_end(Interval(1, "carry", 0, 5, 1)) == 5
    assert data_end(Interval(1, "carry", 0, 5, 1, data_end_ns=None)) == 5
    assert data_end(Interval(1, "carry", 0, 5, 1, data_end_ns=9)) == 9
    tr = kinematic_trial(KinematicConfig(seed=1, noise=True))
    res = identify(tr.samples, keep_states=True)
    new = res.intervals
    old = [Interval(**{k: v for k, v in iv.to_dict().items() if k != "data_end_ns"})
           for iv in new]  # fmt: skip
    a = accepted_indices(res.states, new, 30, 15)
    b = accepted_indices(res.states, old, 30, 15)
    # without data_end the old subtasks lose the samples between the located and decided
    # boundaries (insert_one, whose decided end may come first, aside)
    assert a.keys() == b.keys()
    keys = [k for k in a if k[0] != 3]
    assert all(set(b[k]) <= set(a[k]) for k in keys)
    assert sum(len(a[k]) for k in keys) > sum(len(b[k]) for k in keys)

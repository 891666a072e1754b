"""One-sample outliers are held a sample and dropped (core/ident/outliers.py): the filter's
cases, and a segmenter fed outliers decides exactly as one fed the stream without them."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from propid.core.errors import ConfigError
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.identify import identify
from propid.core.ident.outliers import SpikeFilter
from propid.core.ident.segmenter import OUTLIER_REASON
from propid.core.sim.kinematic import KinematicConfig, kinematic_trial
from propid.core.stream.sample import Sample

_DT = 20_000_000


def _run(points: list[tuple[float, float, float, float]]) -> tuple[list[int], list[int]]:
    """Feed (x, y, θ, fy) at 50 Hz; (released indices in order, dropped indices)."""
    f: SpikeFilter[int] = SpikeFilter(1e-3, 0.03, -0.2)
    out, dropped = [], []
    for i, (x, y, th, fy) in enumerate(points):
        ready, gone = f.update(i, x, y, th, fy, i * _DT)
        out += ready
        if gone:
            dropped.append(i - 1)
    out += f.flush()
    assert f.dropped == len(dropped)
    return out, dropped


def _line(n: int, fy: float = -1.0) -> list[tuple[float, float, float, float]]:
    return [(0.01 + 2e-4 * i, -0.05 + 1e-4 * i, 0.4 + 1e-3 * i, fy) for i in range(n)]


def test_a_sample_off_its_track_and_back_is_dropped() -> None:
    pts = _line(20)
    x, y, th, fy = pts[10]
    pts[10] = (x + 1.5e-3, y - 1.0e-3, th, fy)
    out, dropped = _run(pts)
    assert dropped == [10]
    assert out == [i for i in range(20) if i != 10]


def test_an_angle_outlier_is_dropped() -> None:
    pts = _line(20)
    x, y, th, fy = pts[7]
    pts[7] = (x, y, th + 0.05, fy)
    assert _run(pts)[1] == [7]


def test_a_step_that_stays_is_released_a_sample_late_and_kept() -> None:
    """A contact that jumps and stays (the peg dropping into the hole) is not an outlier:
    the held sample is released with the next one, nothing dropped, the order kept."""
    pts = _line(20)
    for i in range(10, 20):
        x, y, th, fy = pts[i]
        pts[i] = (x, y - 2e-3, th, fy)
    out, dropped = _run(pts)
    assert dropped == [] and out == list(range(20))


def test_out_of_contact_and_small_excursions_are_not_checked() -> None:
    free = _line(20, fy=0.0)
    x, y, th, fy = free[10]
    free[10] = (x + 3e-3, y, th, fy)
    assert _run(free) == (list(range(20)), [])
    small = _line(20)
    x, y, th, fy = small[10]
    small[10] = (x + 0.8e-3, y, th, fy)  # under the 1 mm threshold
    assert _run(small) == (list(range(20)), [])


def test_flush_releases_the_held_sample() -> None:
    pts = _line(12)
    x, y, th, fy = pts[11]
    pts[11] = (x + 2e-3, y, th, fy)
    f: SpikeFilter[int] = SpikeFilter(1e-3, 0.03, -0.2)
    got: list[int] = []
    for i, (x, y, th, fy) in enumerate(pts):
        got += [i] if f.passes(x, y, th, fy, i * _DT) else f.update(i, x, y, th, fy, i * _DT)[0]
    assert got == list(range(11)) and f.holding
    assert f.flush() == [11] and not f.holding


def _with_outliers(samples: list[Sample], at: dict[int, float]) -> list[Sample]:
    out = list(samples)
    for i, dx in at.items():
        out[i] = replace(out[i], x=out[i].x + dx, y=out[i].y - 0.5 * dx)
    return out


def test_a_stream_with_outliers_identifies_as_the_stream_without_them() -> None:
    """Outliers of 1.5–4 mm in contact, one in each contact subtask: the segmenter drops
    exactly them and its intervals and estimates are those of the stream without those
    samples, bit for bit; the held samples' events are stamped one sample later."""
    trial = kinematic_trial(KinematicConfig(seed=4))
    labels = trial.subtask
    at: dict[int, float] = {}
    for sub, dx in zip(range(2, 8), (2e-3, -3e-3, 4e-3, -1.5e-3, 2.5e-3, -2e-3), strict=True):
        idx = np.flatnonzero(labels == sub)
        if sub == 7:  # release: in contact only at its start
            continue
        at[int(idx[len(idx) // 2])] = dx
    bad = identify(_with_outliers(trial.samples, at))
    without = identify([s for i, s in enumerate(trial.samples) if i not in at])
    assert bad.bad_counts == {OUTLIER_REASON: len(at)}
    assert [iv.to_dict() for iv in bad.intervals] == [iv.to_dict() for iv in without.intervals]
    assert bad.estimates == without.estimates
    assert [e.subtask for e in bad.events if e.kind == "enter"] == [2, 3, 4, 5, 6, 7]
    late = [(a, b) for a, b in zip(bad.events, without.events, strict=True) if a != b]
    assert all(a.detected_ns - b.detected_ns == _DT and a.stamp_ns == b.stamp_ns for a, b in late)


def test_clean_streams_lose_nothing() -> None:
    """No sample of clean kinematic trials (with retries) is dropped, and the results are
    those with the check off."""
    for seed in range(3):
        trial = kinematic_trial(KinematicConfig(seed=seed, retry=seed == 2))
        on = identify(trial.samples)
        off = identify(trial.samples, config=SegmenterConfig(outlier_threshold=None))
        assert on.bad_counts == {}
        assert on.estimates == off.estimates
        assert [iv.to_dict() for iv in on.intervals] == [iv.to_dict() for iv in off.intervals]


def test_without_the_check_outliers_bias_the_estimates() -> None:
    """The case the check is for: three 2 mm outliers at the start of the 1-contact
    insertion put an estimate 0.8 mm off with the check off; with it on, the estimates
    are within 0.05 mm of the clean stream's (three samples fewer)."""
    trial = kinematic_trial(KinematicConfig(seed=4))
    first = int(np.flatnonzero(trial.subtask == 3)[0])
    at = {first + d: 2e-3 * (-1) ** j for j, d in enumerate((3, 13, 23))}
    bad = _with_outliers(trial.samples, at)
    clean = identify(trial.samples).estimates

    def worst(res: dict[str, dict[str, float]]) -> float:
        return max(abs(res[k]["value"] - clean[k]["value"]) for k in clean)

    assert worst(identify(bad, config=SegmenterConfig(outlier_threshold=None)).estimates) > 2e-4
    assert worst(identify(bad).estimates) < 5e-5


def test_outlier_thresholds_are_checked() -> None:
    with pytest.raises(ConfigError, match="outlier_threshold"):
        SegmenterConfig(outlier_threshold=-1.0)
    with pytest.raises(ConfigError, match="outlier_angle_threshold"):
        SegmenterConfig(outlier_angle_threshold=0.0)

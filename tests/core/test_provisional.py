"""The fast path (core/ident/provisional.py): provisional transitions, confirmed or retracted."""

from __future__ import annotations

import dataclasses

import pytest

from propid.core.ident.config import SegmenterConfig
from propid.core.ident.segmenter import Segmenter
from propid.core.sim.kinematic import KinematicConfig, kinematic_trial

_FAST = ("provisional", "confirmed", "retracted")


def _true_starts(trial) -> dict[int, int]:
    out: dict[int, int] = {}
    for k, lab in enumerate(trial.subtask):
        if k and lab != trial.subtask[k - 1]:
            out.setdefault(int(lab), k)
    return out


def _first_switch(samples, config=None) -> dict[int, tuple[str, int]]:
    """Per subtask: how the live state first showed it (provisional or enter) and where."""
    seg = Segmenter(None, config, details=False)
    got: dict[int, tuple[str, int]] = {}
    for k, s in enumerate(samples):
        for e in seg.step(s):
            if e.kind in ("provisional", "enter") and e.subtask not in got:
                got[e.subtask] = (e.kind, k)
    return got


@pytest.mark.parametrize("seed", [0, 1])
def test_exact_data_decides_each_boundary_within_three_samples(seed: int) -> None:
    tr = kinematic_trial(KinematicConfig(seed=seed, noise=False))
    truth = _true_starts(tr)
    got = _first_switch(tr.samples)
    for sub in (2, 3, 4, 5, 6):
        kind, k = got[sub]
        assert 0 <= k - truth[sub] <= 3, (sub, kind, k - truth[sub])
    for sub in (3, 4, 5, 6):  # the contact boundaries come from the fast path
        assert got[sub][0] == "provisional", sub
    # release: within 3 samples of the raw force leaving the contact side
    thr = SegmenterConfig().force_threshold
    off = next(k for k in range(truth[7], len(tr.samples)) if tr.samples[k].fy >= thr)
    assert got[7][0] == "provisional" and 0 <= got[7][1] - off <= 3


def test_noisy_stationary_contact_does_not_flip() -> None:
    """Two minutes of a rocked, noisy slide, then flush in the hole: no provisional
    transition while the contact does not change."""
    for label, cfg in (
        (2, KinematicConfig(seed=21, slide_s=120.0)),
        (6, KinematicConfig(seed=22, complete_s=120.0)),
    ):
        tr = kinematic_trial(cfg)
        last = max(k for k, lab in enumerate(tr.subtask) if lab == label) - 100
        seg = Segmenter(details=False)
        inside = False
        kinds = []
        for s in tr.samples[:last]:
            for e in seg.step(s):
                inside = inside or (e.kind == "enter" and e.subtask == label)
                if inside and e.kind in _FAST:
                    kinds.append((e.kind, e.subtask))
        assert inside, label
        # only the confirmation of the provisional that led into the subtask, if any
        assert kinds in ([], [("confirmed", label)]), (label, kinds)


def test_a_provisional_not_confirmed_is_retracted_with_an_event() -> None:
    """The corner dips 2 mm under the table line for a tenth of a second mid-slide: the
    leaving test fires, the slide goes on, and the provisional insert_one is retracted."""
    tr = kinematic_trial(KinematicConfig(seed=4))
    slide = [k for k, lab in enumerate(tr.subtask) if lab == 2]
    mid = slide[len(slide) * 3 // 4]
    samples = list(tr.samples)
    for k in range(mid, mid + 5):
        samples[k] = dataclasses.replace(samples[k], y=samples[k].y - 0.002)
    seg = Segmenter(details=False)
    events = []
    states = []
    for s in samples:
        st = seg.update(s)
        states.append(st.provisional)
        events.extend(e for e in st.events if e.kind in _FAST)
    first = events[:2]
    assert [(e.kind, e.subtask) for e in first] == [("provisional", 3), ("retracted", 3)]
    assert first[0].detected_ns <= samples[mid + 5].stamp_ns  # within the dip
    assert first[1].reason == "not confirmed"
    k_prov = next(k for k, p in enumerate(states) if p == 3)
    assert mid <= k_prov <= mid + 5 and states[k_prov - 1] is None


@pytest.mark.parametrize("retry", [False, True])
def test_fast_path_off_gives_the_full_tests_decisions(retry: bool) -> None:
    """The fast path adds events and a state field, nothing else: the full tests' events,
    intervals and estimates are the same with it off (the paper's behaviour)."""
    tr = kinematic_trial(KinematicConfig(seed=5, retry=retry))
    runs = {}
    for on in (True, False):
        seg = Segmenter(None, SegmenterConfig(fast_path=on), details=False)
        events = [e for s in tr.samples for e in seg.step(s)]
        runs[on] = (events, seg.intervals(), seg.estimates().to_dict())
    on_events, off_events = runs[True][0], runs[False][0]
    assert any(e.kind == "provisional" for e in on_events)
    assert not any(e.kind in _FAST for e in off_events)
    assert [e for e in on_events if e.kind not in _FAST] == off_events
    assert runs[True][1] == runs[False][1] and runs[True][2] == runs[False][2]


def test_a_single_unknown_that_trends_is_not_entered() -> None:
    """The lowest corner still descending along the wall (2-contact insertion) keeps the
    depth's σ within a few samples' noise; its trend is what tells it from the bottom."""
    from types import SimpleNamespace

    from propid.core.ident.provisional import _drifting
    from propid.core.ident.window_ls import WindowedLS

    def hyp(values: list[float]) -> SimpleNamespace:
        wls = WindowedLS(1, len(values))
        for v in values:
            wls.update((1.0,), v)
        assert wls.taus() == values
        return SimpleNamespace(tests=[SimpleNamespace(kind="single", wls=wls)])

    depth = 0.02
    descending = [depth + 3.0e-5 * i for i in range(5)]  # 1.5 mm/s at 50 Hz: σ 47 µm
    still = [depth + d for d in (2e-5, -1e-5, 3e-5, -2e-5, 0.0)]
    assert _drifting(hyp(descending), 6.0e-5)
    assert not _drifting(hyp(still), 6.0e-5)
    wrapped = WindowedLS(1, 3)  # the ring buffer read oldest first once it wraps
    for v in (1.0, 2.0, 3.0, 4.0):
        wrapped.update((1.0,), v)
    assert wrapped.taus() == [2.0, 3.0, 4.0]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [7, 22])
def test_simulated_trials_decide_every_boundary(seed: int) -> None:
    """Seed 7 once showed seat 2 s early (a slow descent in 2-contact insertion passed the
    short test), seed 22 missed insert_one before a retry (the CUSUM restarted when the
    slide's estimate was refreshed): every true boundary is now shown, insert_one and seat
    not before they happened; complete up to 6 samples early (simulated time: the side's
    residual d·sin(θ − atan M) falls within the short test's 0.15 mm while the peg is still
    0.4° from flush at 20 mm depth; 54 ms early is the 50-trial median, bench/accuracy.py)."""
    import numpy as np

    from propid.core.eval import scoring
    from propid.core.sim.trial import TrialConfig, run_trial
    from propid.core.stream.decimate import Decimator

    dec, samples, stamps, labels = Decimator(), [], [], []
    for raw, truth in run_trial(TrialConfig(seed=seed, randomise=True)):
        samples.extend(dec.update(raw))
        stamps.append(raw.stamps_ns())
        labels.append(truth.subtask)
    runs = scoring.label_runs(np.concatenate(stamps), np.concatenate(labels))
    seg = Segmenter(details=False)
    events = [e for s in samples for e in seg.step(s)]
    delays = scoring.decided_delays(runs, scoring.live_changes(events))
    assert delays and all(d is not None for _a, _b, d in delays), delays
    period = 20_000_000
    early = {b: d for _a, b, d in delays}
    assert early[3] > -period and early[5] > -period, delays
    assert all(d > -6 * period for d in early.values()), delays

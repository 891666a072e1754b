"""Segmenter figures: windowed RLS vs batch lstsq, offline identify throughput, accuracy on
the reference trial and the R² vs χ² comparison (one run, printed).

    python bench/segmenter.py            # an hour of synthetic 50 Hz data (~180 000 samples)
    python bench/segmenter.py --minutes 5 --repeat 1 --jobs 2

``offline_samples_per_s`` is the parallel figure: the stream's trials (1 s apart, so the
trial splitter separates them) identified by ``--jobs`` worker processes as
``propid identify --jobs N`` does (services/parallel.py), pool start-up included; beside it
the single-process figures, for the same trials one after another and for ``identify`` over
the whole stream without gaps (one segmenter throughout).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rls_speed import measure  # noqa: E402  (bench/rls_speed.py, beside this file)

from propid.core.ident.config import SegmenterConfig, TestMode  # noqa: E402
from propid.core.ident.identify import identify  # noqa: E402
from propid.core.model.properties import LENGTH_KEYS, PROPERTY_KEYS  # noqa: E402
from propid.core.sim.kinematic import PERIOD_NS, KinematicConfig, kinematic_trial  # noqa: E402
from propid.core.stream.trials import split_trials  # noqa: E402
from propid.services.parallel import map_trials  # noqa: E402


def _stream(seconds: float, gap_ns: int = PERIOD_NS) -> list:
    """Consecutive kinematic trials (every fourth with a retry), ``gap_ns`` from the last
    sample of one to the first of the next (default: continuous stamps)."""
    out: list = []
    start = 0
    seed = 0
    while len(out) * PERIOD_NS * 1e-9 < seconds:
        tr = kinematic_trial(KinematicConfig(seed=seed, retry=seed % 4 == 3, start_ns=start))
        out.extend(tr.samples)
        start = out[-1].stamp_ns + gap_ns
        seed += 1
    return out


#: What ``propid identify`` runs: the fast path's provisional transitions are off offline
#: (``--provisional`` turns them on; estimates and confirmed events are the same either way).
OFFLINE = SegmenterConfig(fast_path=False)


def _identify_trial(samples: list) -> dict:
    return identify(samples, config=OFFLINE).to_dict()


def _identify_trial_fast(samples: list) -> dict:
    return identify(samples).to_dict()


def _best_rate(n: int, run, repeat: int) -> tuple[float, list[float], object]:
    """(best samples/s, all rates, the answer) of ``repeat`` runs; all must agree."""
    rates, answer = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        got = run()
        rates.append(n / (time.perf_counter() - t0))
        if answer is not None and got != answer:
            raise SystemExit("identify gave different answers on the same stream")
        answer = got
    return max(rates), sorted(rates), answer


def _parallel(minutes: float, jobs: int, repeat: int) -> None:
    """The trials of the stream, 1 s apart, by ``jobs`` processes and by one."""
    samples = _stream(minutes * 60.0, gap_ns=1_000_000_000)
    trials = list(split_trials(samples))
    par, par_all, answer = _best_rate(
        len(samples), lambda: map_trials(_identify_trial, trials, jobs), repeat
    )
    ser, _, serial = _best_rate(
        len(samples), lambda: map_trials(_identify_trial, trials, 1), repeat
    )
    if serial != answer:
        raise SystemExit(f"--jobs {jobs} gave answers different from the serial run")
    fast, _, _ = _best_rate(
        len(samples), lambda: map_trials(_identify_trial_fast, trials, jobs), repeat
    )
    print(f"offline_samples_per_s: {par:.0f}")
    print(
        f"  (propid identify --jobs {jobs}, fast path off as offline: {len(trials)} trials in "
        f"{jobs} processes, services/parallel.py, best of {repeat}: "
        f"{', '.join(f'{x:.0f}' for x in par_all)}; single-process, the same trials one after "
        f"another: {ser:.0f}; same answers; --jobs {jobs} with the live fast path on "
        f"(--provisional): {fast:.0f})"
    )


def _boundaries(trial, result) -> list[float]:
    truth = {}
    for k, lab in enumerate(trial.subtask):
        if k and lab != trial.subtask[k - 1]:
            truth.setdefault(int(lab), trial.samples[k].stamp_ns)
    return [
        round((e.stamp_ns - truth[e.subtask]) * 1e-9, 2)
        for e in result.events
        if e.kind == "enter" and e.subtask in truth
    ]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--repeat", type=int, default=3, help="identify runs; the best is printed")
    ap.add_argument("--jobs", type=int, default=2, help="processes for the parallel figure")
    args = ap.parse_args()

    rls = measure()
    print(f"rls_vs_batch_speedup: {rls['rls_vs_batch_speedup']:.2f}")
    print(
        f"  rls_us_per_step: {rls['rls_us_per_step']:.2f}  "
        f"batch_us_per_step: {rls['batch_us_per_step']:.2f}  "
        f"max_rel_diff_theta: {rls['max_rel_diff_theta']:.2e}"
    )

    _parallel(args.minutes, args.jobs, args.repeat)
    samples = _stream(args.minutes * 60.0)
    # The best of ``--repeat`` runs (as timeit reports the minimum): on a shared machine the
    # slower runs measure the neighbours. Every run must give the same answer.
    walls, cpus, res = [], [], None
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        c0 = time.process_time()
        r = identify(samples, config=OFFLINE)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
        if res is not None and r.to_dict() != res.to_dict():
            raise SystemExit("identify gave different answers on the same stream")
        res = r
    assert res is not None
    dt = min(walls)
    rates = sorted(len(samples) / w for w in walls)
    print(
        f"  single-process, identify over the whole stream (continuous stamps): "
        f"{len(samples) / dt:.0f} samples/s (best of {args.repeat}: "
        f"{', '.join(f'{x:.0f}' for x in rates)}; "
        f"{len(samples) / min(cpus):.0f} samples per CPU second)"
    )
    cycles = sum(1 for e in res.events if e.kind == "cycle")
    retries = sum(1 for e in res.events if e.kind == "retry")
    print(
        f"  samples: {len(samples)} ({len(samples) / 50 / 60:.1f} min of 50 Hz), "
        f"{dt:.2f} s, cycles: {cycles}, retries: {retries}"
    )

    # Accuracy on the reference geometry with PHANToM-class noise, and R² vs χ².
    for mode in (TestMode.R2, TestMode.CHI2):
        worst: dict[str, float] = {}
        for seed in range(10):
            tr = kinematic_trial(KinematicConfig(seed=seed))
            r = identify(tr.samples, config=SegmenterConfig(test_mode=mode))
            truth = tr.geometry.as_properties()
            for k in PROPERTY_KEYS:
                e = r.estimates.get(k)
                err = abs(e["value"] - truth[k]) if e else float("inf")
                worst[k] = max(worst.get(k, 0.0), err)
            if seed == 0:
                print(
                    f"boundary_error_s[{mode.value}] seed 0 (subtasks 2..7): {_boundaries(tr, r)}"
                )
        for k in PROPERTY_KEYS:
            if k in LENGTH_KEYS:
                print(f"max_abs_error_mm[{mode.value}] {k}: {worst[k] * 1e3:.3f}")
            else:
                print(f"max_abs_error[{mode.value}] {k}: {worst[k]:.5f}")


if __name__ == "__main__":
    main()

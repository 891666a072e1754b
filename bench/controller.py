"""Controller benchmark: cost of one full 10 kHz control step with the simulated world, and
the real-time pacing quality of the sleep-then-spin scheme beside plain time.sleep pacing.

    python bench/controller.py [--seconds 20] [--steps 200000]

Prints ``key value`` lines:
- ``step_us_median``, ``step_us_p99``: one ``SimulatedTrial.step()`` (operator every 10th
  step, master, eq. 8 law, remote arm, contacts, truth, buffering), timed one by one with
  perf_counter_ns (the timer's own cost, ``timer_us``, is included and printed);
  ``block_step_us_mean``: per-step cost of ``run_block(100)`` including packing the block.
- for each pacing mode (``spin`` = ours, ``sleep`` = the time.sleep baseline), a real-time run
  of ``--seconds`` stepping the trial and packing a block every 100 steps: ``rate_hz``,
  ``lateness_us_p50/p99/max``, ``overruns`` (steps started > 1 period late).
Targets (issue 3): median ≤ 20 µs; rate within 0.05 % of 10 000 Hz; p99 lateness ≤ 50 µs.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

from propid.core.sim.trial import SimulatedTrial, TrialConfig
from propid.services.pacing import Pacer, PacingConfig, run_paced


def _fresh(seed: int) -> SimulatedTrial:
    return SimulatedTrial(TrialConfig(seed=seed, randomise=True, max_seconds=1e9))


def step_cost(n: int) -> dict[str, float]:
    trial = _fresh(0)
    clock = time.perf_counter_ns
    timer = sorted(-(clock() - clock()) for _ in range(10_000))[5_000] / 1e3
    costs = []
    seed = 0
    for _ in range(2_000):
        trial.step()
    while len(costs) < n:
        for _ in range(100):
            t0 = clock()
            trial.step()
            costs.append(clock() - t0)
        trial.take_block()
        if trial.operator.done:
            seed += 1
            trial = _fresh(seed)
    costs.sort()
    trial = _fresh(0)
    t0 = clock()
    blocks = n // 100
    for _ in range(blocks):
        trial.run_block(100)
    block_mean = (clock() - t0) / (blocks * 100) / 1e3
    return {
        "step_us_median": statistics.median(costs) / 1e3,
        "step_us_p99": costs[int(0.99 * len(costs))] / 1e3,
        "timer_us": timer,
        "block_step_us_mean": block_mean,
    }


def paced(mode: str, seconds: float, **kw: int) -> dict[str, float]:
    trial = _fresh(1)
    n = int(seconds * 10_000)
    count = [0]

    def step() -> None:
        trial.step()
        count[0] += 1
        if count[0] % 100 == 0:
            trial.take_block()

    pacer = Pacer(PacingConfig(mode=mode, **kw))
    out = run_paced(step, pacer, n)
    rt = pacer.realtime_report
    out["realtime"] = ", ".join(rt) if rt else "none"  # type: ignore[assignment]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="length of each real-time run")
    ap.add_argument("--steps", type=int, default=200_000, help="steps timed for the step cost")
    ap.add_argument(
        "--rt-priority", type=int, default=10, help="SCHED_FIFO priority of the spin run (0: off)"
    )
    ap.add_argument("--spin-us", type=int, default=60, help="spin margin before a deadline")
    ap.add_argument("--skip-cost", action="store_true", help="skip the step-cost part")
    ap.add_argument("--modes", default="spin,sleep", help="pacing modes to run")
    args = ap.parse_args(argv)
    print(f"python {sys.version.split()[0]}, {os.cpu_count()} cpus, load {os.getloadavg()}")
    if not args.skip_cost:
        for k, v in step_cost(args.steps).items():
            print(f"{k} {v:.2f}")
    runs: dict[str, dict] = {}
    for mode in args.modes.split(","):
        s = runs[mode] = paced(
            mode, args.seconds, rt_priority=args.rt_priority, spin_ns=args.spin_us * 1000
        )
        print(f"# pacing={mode} ({'sleep-then-spin' if mode == 'spin' else 'time.sleep'})")
        print(f"{mode}_rate_hz {s['rate_hz']:.2f}")
        print(f"{mode}_rate_error_pct {100 * (s['rate_hz'] / 10_000 - 1):+.4f}")
        for q in ("p50", "p99", "max"):
            print(f"{mode}_lateness_us_{q} {s['lateness_us_' + q]:.1f}")
        print(f"{mode}_overruns {int(s['overruns'])}")
        print(f"{mode}_realtime {s['realtime']}")
    print(f"load_after {os.getloadavg()}")
    if "spin" in runs:  # the figures of the issue, for the pacing scheme the controller uses
        s = runs["spin"]
        print("# summary: sleep-then-spin pacing (the controller's), ratios against time.sleep")
        print(f"rate_hz: {s['rate_hz']:.2f}")
        print(f"lateness_us_p99: {s['lateness_us_p99']:.1f}")
        print(f"lateness_us_max: {s['lateness_us_max']:.1f}")
        if "sleep" in runs and s["lateness_us_p99"] > 0:
            b = runs["sleep"]
            print(f"lateness_p99_vs_sleep: {b['lateness_us_p99'] / s['lateness_us_p99']:.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

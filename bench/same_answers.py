"""Same answers before and after a refactor: dump identification outputs, or compare two dumps.

    python bench/same_answers.py --save before.json [--trials 50] [--minutes 10]
    python bench/same_answers.py --compare before.json [--trials 50] [--minutes 10]

What is dumped: for each of ``--trials`` accuracy-bench trials (``TrialConfig(seed=i,
randomise=True)``, the default decimator) and each test mode, the live path's outputs — the
segmenter's chained estimates, intervals and events, the joint refinement's estimates with and
without the simulated arm's compliance, and the compensated segmenter's outputs (what
bench/accuracy.py's ``final`` variant runs); and ``identify`` over ``--minutes`` of the
synthetic stream bench/segmenter.py times (R² and χ²). ``--compare`` prints the largest
relative difference over every number (``max_rel_diff``) and the count of differing
non-numbers (``mismatches``); it exits 1 unless max_rel_diff ≤ 1e-12 and mismatches is 0.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import replace
from multiprocessing import Pool
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from segmenter import _stream  # noqa: E402  (bench/segmenter.py)

from propid.core.ident.config import SegmenterConfig, TestMode  # noqa: E402
from propid.core.ident.identify import identify  # noqa: E402
from propid.core.ident.refine import RefineConfig  # noqa: E402
from propid.core.ident.refiner import Refiner  # noqa: E402
from propid.core.ident.segmenter import Segmenter  # noqa: E402
from propid.core.sim.trial import TrialConfig, run_trial  # noqa: E402
from propid.core.sim.world import sim_arm_compliance  # noqa: E402
from propid.core.stream.decimate import Decimator  # noqa: E402
from propid.services.rig import rig_refine_config, rig_segmenter_config  # noqa: E402

TOLERANCE = 1e-12
#: Segmenter settings of every run (``--paper``: the fast path and the anchoring off).
SEGMENTER: dict[str, Any] = {}


def _live(samples: list[Any], cfg: SegmenterConfig, rc: RefineConfig) -> dict[str, Any]:
    sg = Segmenter(None, cfg, details=False)
    rec = Refiner(sg.task, rc)
    events = []
    for smp in samples:
        st = sg.update(smp)
        events.extend(e.to_dict() for e in st.events)
        rec.update(smp, st)
    intervals = sg.intervals()
    res = rec.result(intervals, sg.refine_start)
    return {
        "chained": sg.estimates().to_dict(),
        "intervals": [i.to_dict() for i in intervals],
        "events": events,
        "refined": {"ok": res.ok, "estimates": res.estimates},
    }


def _trial(seed: int) -> dict[str, Any]:
    dec = Decimator()
    samples: list[Any] = []
    for raw, _truth in run_trial(TrialConfig(seed=seed, randomise=True)):
        samples.extend(dec.update(raw))
    comp = sim_arm_compliance(TrialConfig())
    rig = {"arm_compliance": comp[0], "arm_angular_compliance": comp[1]}
    out: dict[str, Any] = {}
    for mode in (TestMode.R2, TestMode.CHI2):
        cfg = SegmenterConfig(test_mode=mode, **SEGMENTER)
        rc = RefineConfig(window=cfg.window, boundary_guard=cfg.boundary_guard)
        out[f"{mode.value}/plain"] = _live(samples, cfg, rc)
        out[f"{mode.value}/comp"] = _live(
            samples, rig_segmenter_config(cfg, rig), rig_refine_config(rc, rig)
        )
        out[f"{mode.value}/refined_comp_only"] = _live(
            samples, cfg, replace(rc, compliance=comp[0], angular_compliance=comp[1])
        )["refined"]
    return out


def dump(trials: int, minutes: float) -> dict[str, Any]:
    with Pool(2, initializer=SEGMENTER.update, initargs=(dict(SEGMENTER),)) as pool:
        per_trial = pool.map(_trial, range(trials), chunksize=1)
    stream = _stream(minutes * 60.0)
    return {
        "trials": per_trial,
        "stream": {
            m.value: identify(stream, config=SegmenterConfig(test_mode=m, **SEGMENTER)).to_dict()
            for m in (TestMode.R2, TestMode.CHI2)
        },
    }


def _diff(a: Any, b: Any, path: str, acc: dict[str, Any]) -> None:
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                acc["mismatches"].append(f"{path}/{k}: only in {'before' if k in a else 'after'}")
            else:
                _diff(a[k], b[k], f"{path}/{k}", acc)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            acc["mismatches"].append(f"{path}: length {len(a)} before, {len(b)} after")
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            _diff(x, y, f"{path}[{i}]", acc)
    elif (
        isinstance(a, float | int)
        and isinstance(b, float | int)
        and not isinstance(a, bool)
        and not isinstance(b, bool)
    ):
        if a == b or (math.isnan(a) and math.isnan(b)):
            return
        rel = abs(a - b) / max(abs(a), abs(b))
        if rel > acc["max_rel_diff"]:
            acc["max_rel_diff"], acc["where"] = rel, path
    elif a != b:
        acc["mismatches"].append(f"{path}: {a!r} before, {b!r} after")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--save", type=Path, help="write the dump to this JSON file")
    g.add_argument("--compare", type=Path, help="compare a fresh dump with this JSON file")
    p.add_argument("--trials", type=int, default=50, help="accuracy-bench trials (seeds 0..N-1)")
    p.add_argument("--minutes", type=float, default=10.0, help="minutes of synthetic stream")
    p.add_argument(
        "--paper",
        action="store_true",
        help="the paper's decisions: fast path, anchoring and outlier check off (fast_path = "
        "false, anchor_after = 0, min_spread_sigmas = none, outlier_threshold = none, "
        "known_overlap = 0)",
    )
    a = p.parse_args(argv)
    if a.paper:
        SEGMENTER["fast_path"] = False
        SEGMENTER["anchor_after"] = 0
        SEGMENTER["min_spread_sigmas"] = None
        SEGMENTER["outlier_threshold"] = None
        SEGMENTER["known_overlap"] = 0
    now = json.loads(json.dumps(dump(a.trials, a.minutes)))
    if a.save:
        a.save.write_text(json.dumps(now))
        print(f"saved {a.trials} trials and {a.minutes} min of stream to {a.save}")
        return 0
    before = json.loads(a.compare.read_text())
    acc: dict[str, Any] = {"max_rel_diff": 0.0, "where": None, "mismatches": []}
    _diff(before, now, "", acc)
    print(f"max_rel_diff: {acc['max_rel_diff']:.3e} (at {acc['where']})")
    print(f"mismatches: {len(acc['mismatches'])}")
    for m in acc["mismatches"][:20]:
        print(f"  {m}")
    return 0 if acc["max_rel_diff"] <= TOLERANCE and not acc["mismatches"] else 1


if __name__ == "__main__":
    sys.exit(main())

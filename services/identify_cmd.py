"""``propid identify FILE… [--json] [--source sample|raw] [--jobs N]``: the identification
core run in-process over an archive.

The archive's 50 Hz samples (recorded, or the raw blocks re-decimated) are split into trials
exactly as the live segmenter service splits them (core/trials.py, ``trial_gap_s``), and each
trial is identified by the live service's own code: the core Segmenter with the joint
refinement recorder (core/refiner.py ``identify_refined``), the final estimates chosen by
core/refine.py ``final_estimates`` — so the estimates equal the live run's. The arm compliance
the refinement compensates is the rig's, read from the archive's metadata (what the recorder
stored of ``[common]``), unless ``arm_compliance``/``arm_angular_compliance`` are given.
Output (``--json``: one JSON object)::

    {"estimates": {KEY: {"value", "std", "n", "source", ...}},   # last trial, final
     "chained": {...}, "refined": {...},                          # last trial
     "truth": {KEY: V},            # the last trial's, only when the archive has sim/truth
     "files": [...], "n_samples": N, "bad_input": {...}, "n_trials": T,
     "trials": [{"trial", "start_ns", "end_ns", "n_samples", "estimates", "chained",
                 "refined", "bad_input", "truth" (when recorded),
                 "intervals": [{"subtask", "name", "attempt", "start_ns", "end_ns",
                                "data_end_ns", "decided_ns"}],   # located start/end
                 "events": [{"kind", "subtask", "name", "stamp_ns", "detected_ns",
                             "attempt", "reason"}]}, ...]}

``start_ns``/``end_ns`` are the subtask's boundaries located in hindsight, ``decided_ns`` the
sample at which its entry was decided (its ``enter`` event's ``detected_ns``). Without
``--json``: one labelled table (mm, slope) per trial against that trial's truth. A progress
bar goes to stderr for long archives when stderr is a terminal (total from
``archive.count_messages``); exit 2 for a missing or non-MCAP file, 1 for an MCAP file with no
propid data or no samples.
"""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any, Literal, TextIO

from propid.core.errors import ConfigError
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.refine import RefineConfig, final_estimates
from propid.core.ident.refiner import identify_refined
from propid.core.model.properties import LENGTH_KEYS, PROPERTY_KEYS
from propid.core.model.task import TaskDecomposition, load_task
from propid.core.stream.trials import split_trials

from .config import register_section
from .parallel import map_trials

#: Archives with at least this many messages get a progress bar (unless ``progress`` is off).
PROGRESS_MIN_MESSAGES = 20_000


@dataclass
class Config:
    """``[identify]``: ``files`` (MCAP files or folders), ``json`` output, ``source``
    "sample" (recorded samples) or "raw" (re-decimated raw blocks), ``rig`` (one rig's keys;
    "" = any), ``trial_gap_s`` and ``task_file`` and ``core`` as the segmenter service's
    (keep them equal to get the live results), ``progress`` "auto" | "on" | "off";
    ``refine`` the joint refinement's config and ``refine_enabled`` whether to run it;
    ``arm_compliance`` (m/N) / ``arm_angular_compliance`` (rad/(N·m)): None = the rig's, from
    the archive's metadata (no compensation when the archive has none); ``jobs`` worker
    processes identifying the trials in parallel (services/parallel.py; same answers);
    ``provisional``: also run the live fast path's provisional transitions (events
    provisional/confirmed/retracted). Off by default: offline there is nothing to decide
    early, and the estimates, intervals and confirmed events are the same either way
    (core/ident/provisional.py changes no decision of the full tests)."""

    files: list[str] = field(default_factory=list)
    json: bool = False
    source: Literal["sample", "raw"] = "sample"
    rig: str = ""
    trial_gap_s: float = 0.5
    task_file: str = ""
    core: SegmenterConfig = field(default_factory=SegmenterConfig)
    progress: Literal["auto", "on", "off"] = "auto"
    refine: RefineConfig = field(default_factory=RefineConfig)
    refine_enabled: bool = True
    arm_compliance: float | None = None
    arm_angular_compliance: float | None = None
    jobs: int = 1
    provisional: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.jobs, int) or isinstance(self.jobs, bool) or self.jobs < 1:
            raise ConfigError("identify.jobs", "an integer >= 1 (worker processes)", self.jobs)
        if self.source not in ("sample", "raw"):
            raise ConfigError("identify.source", "'sample' or 'raw'", self.source)
        if not (
            isinstance(self.trial_gap_s, int | float)
            and math.isfinite(self.trial_gap_s)
            and self.trial_gap_s > 0
        ):
            raise ConfigError("identify.trial_gap_s", "a positive number (s)", self.trial_gap_s)


register_section("identify", Config)


class _Progress:
    """A one-line progress bar on ``stream`` (``\\r``-rewritten), shown only when enabled."""

    def __init__(self, total: int | None, stream: TextIO, enabled: bool) -> None:
        self.total = total
        self.stream = stream
        self.enabled = enabled
        self._shown = -1

    def __call__(self, n: int) -> None:
        if not self.enabled:
            return
        if self.total:
            pct = min(100, int(100 * n / self.total))
            if pct == self._shown:
                return
            self._shown = pct
            bar = "#" * (pct // 4)
            self.stream.write(f"\ridentify [{bar:<25}] {pct:3d}% ({n}/{self.total} messages)")
        else:
            self.stream.write(f"\ridentify: {n} messages")
        self.stream.flush()

    def done(self) -> None:
        if self.enabled and self._shown >= 0 or (self.enabled and not self.total):
            self.stream.write("\n")
            self.stream.flush()


def run_identify(
    files: Iterable[str | Path],
    *,
    source: Literal["sample", "raw"] = "sample",
    rig: str | None = None,
    trial_gap_s: float = 0.5,
    task_file: str = "",
    core: SegmenterConfig | None = None,
    progress: Any = None,
    refine: RefineConfig | None = None,
    refine_enabled: bool = True,
    arm_compliance: float | None = None,
    arm_angular_compliance: float | None = None,
    jobs: int = 1,
    provisional: bool = False,
) -> dict[str, Any]:
    """The output object (module docstring) for an archive; raises ArchiveError when it
    cannot be read. ``provisional``: keep the live fast path on (Config)."""
    from .replay import priors_from_archive, samples_from_archive, truths_from_archive
    from .rig import rig_refine_config, rig_segmenter_config

    paths = [str(f) for f in files]
    task = load_task(task_file or None)
    rig_common = archived_common(paths)
    rcfg = rig_refine_config(
        refine or RefineConfig(), rig_common, arm_compliance, arm_angular_compliance
    )
    core = rig_segmenter_config(
        core or SegmenterConfig(), rig_common, arm_compliance, arm_angular_compliance
    )
    if not provisional:
        core = replace(core, fast_path=False)
    errors: list[str] = []
    samples = samples_from_archive(paths, source, rig=rig or None, errors=errors, progress=progress)
    chunks = list(split_trials(samples, int(round(trial_gap_s * 1e9))))
    calibrated = rcfg.compliance is not None
    priors = [] if calibrated else priors_from_archive(paths, rig=rig or None)
    jobs_in = [(c, *_trial_configs(c, core, rcfg, priors)) for c in chunks]
    one = partial(_identify_trial, task=task, refine=refine_enabled)
    trials = [{"trial": k, **t} for k, t in enumerate(map_trials(one, jobs_in, jobs))]
    last = trials[-1] if trials else {}
    out: dict[str, Any] = {
        "estimates": last.get("estimates", {}),
        "chained": last.get("chained", {}),
        "refined": last.get("refined"),
        "compliance": {"m_per_n": rcfg.compliance, "rad_per_nm": rcfg.angular_compliance},
    }
    _attach_truths(trials, truths_from_archive(paths, rig=rig or None))
    if trials and "truth" in trials[-1]:
        out["truth"] = trials[-1]["truth"]
    out["files"] = paths
    out["n_samples"] = sum(t["n_samples"] for t in trials)
    out["n_trials"] = len(trials)
    out["bad_input"] = trials[-1]["bad_input"] if trials else {}
    out["undecodable"] = len(errors)
    out["trials"] = trials
    return out


def trial_timeline(res: Any) -> dict[str, Any]:
    """A trial's ``intervals`` (located start/end; ``decided_ns``: the ``detected_ns`` of the
    enter event at the interval's start, None for the subtask the trial starts in),
    ``events`` and ``end_ns`` (its last interval's end) as plain data."""
    decided = {(e.subtask, e.stamp_ns): e.detected_ns for e in res.events if e.kind == "enter"}
    intervals = [
        {**iv.to_dict(), "decided_ns": decided.get((iv.subtask, iv.start_ns))}
        for iv in res.intervals
    ]
    ends = [iv["end_ns"] for iv in intervals if iv["end_ns"] is not None]
    return {
        "end_ns": max(ends) if ends else None,
        "intervals": intervals,
        "events": [e.to_dict() for e in res.events],
    }


def _attach_truths(trials: list[dict[str, Any]], truths: list[tuple[int, Any]]) -> None:
    """Each trial's simulated truth (geometry at its start), where the archive has one."""
    from .replay import truth_at

    for t in trials:
        geometry = truth_at(truths, t["start_ns"])
        if geometry is not None:
            t["truth"] = geometry.as_properties()


def _trial_configs(
    chunk: list[Any],
    core: SegmenterConfig,
    rcfg: RefineConfig,
    priors: list[tuple[int, dict[str, float]]],
) -> tuple[SegmenterConfig, RefineConfig]:
    """The configs for one trial: with the compliance the live segmenter started that trial
    from (its archived estimates' ``rig_prior``), as it ran it; else the archive's."""
    from .rig import rig_refine_config, rig_segmenter_config

    start, end = chunk[0].stamp_ns, chunk[-1].stamp_ns
    prior = next((p for t, p in priors if start <= t <= end), None)
    if not prior:
        return core, rcfg
    return rig_segmenter_config(core, prior), rig_refine_config(rcfg, prior)


def _identify_trial(
    item: tuple[list[Any], SegmenterConfig, RefineConfig],
    task: TaskDecomposition,
    refine: bool,
) -> dict[str, Any]:
    """One trial's entry of the output (without its index): samples and configs."""
    chunk, core, rcfg = item
    res, refined = identify_refined(chunk, task, core, rcfg)
    return {
        "start_ns": chunk[0].stamp_ns,
        "n_samples": res.n_samples,
        "estimates": final_estimates(res.estimates, refined) if refine else res.estimates,
        "chained": res.estimates,
        "refined": refined.to_dict() if refine else None,
        "bad_input": dict(res.bad_counts),
        **trial_timeline(res),
    }


def archived_common(paths: Iterable[str | Path]) -> dict[str, Any]:
    """The ``[common]`` section the recorder stored in the archive's metadata (the first
    file's that has one), or {} when there is none."""
    from .archive import read_metadata

    for meta in read_metadata(paths):
        text = meta.data.get("config")
        if meta.name != "propid" or not text:
            continue
        try:
            common = json.loads(text).get("common")
        except (ValueError, AttributeError):
            continue
        if isinstance(common, dict):
            return common
    return {}


def format_table(estimates: dict[str, Any], truth: dict[str, float] | None) -> str:
    """Estimates (± std) against the truth: lengths in mm, the slope as is."""
    lines = [f"{'property':<16} {'estimate':>10} {'± std':>8} {'truth':>10} {'error':>8}  unit"]
    for k in PROPERTY_KEYS:
        e = estimates.get(k)
        scale, unit = (1e3, "mm") if k in LENGTH_KEYS else (1.0, "")
        t = truth.get(k) if truth else None
        est = f"{e['value'] * scale:10.3f}" if e else f"{'—':>10}"
        std = f"{e['std'] * scale:8.3f}" if e else f"{'':>8}"
        tru = f"{t * scale:10.3f}" if t is not None else f"{'':>10}"
        err = f"{(e['value'] - t) * scale:+8.3f}" if e and t is not None else f"{'':>8}"
        lines.append(f"{k:<16} {est} {std} {tru} {err}  {unit}")
    return "\n".join(lines)


def format_trials(out: dict[str, Any]) -> str:
    """One labelled table per trial: ``trial K: start S s, N samples`` and its table."""
    blocks = []
    for t in out.get("trials", []):
        span = ""
        if t.get("end_ns") is not None:
            span = f"–{t['end_ns'] / 1e9:.3f}"
        head = (
            f"trial {t['trial']} ({t['start_ns'] / 1e9:.3f}{span} s, {t['n_samples']} samples, "
            f"{len(t.get('intervals', []))} subtask runs)"
        )
        blocks.append(head + "\n" + format_table(t["estimates"], t.get("truth")))
    return "\n\n".join(blocks)


def _progress_enabled(setting: str, total: int | None, stream: TextIO) -> bool:
    """``on``: always; ``auto``: a long archive and ``stream`` a terminal; ``off``: never."""
    if setting == "on":
        return True
    tty = hasattr(stream, "isatty") and stream.isatty()
    return setting == "auto" and tty and (total or 0) >= PROGRESS_MIN_MESSAGES


def main(config: Config) -> int:
    """``propid identify``: 0 on success; 2 when a file is missing, not MCAP or unreadable;
    1 when the files hold no propid samples."""
    from .archive import ArchiveError, count_messages
    from .inputs import InputError, archive_inputs, require_propid_data

    try:
        require_propid_data(archive_inputs(config.files))
    except InputError as e:
        print(f"propid identify: error: {e}", file=sys.stderr)
        return e.rc
    try:
        total = count_messages(config.files) if config.progress != "off" else None
        bar = _Progress(total, sys.stderr, _progress_enabled(config.progress, total, sys.stderr))
        out = run_identify(
            config.files,
            source=config.source,
            rig=config.rig,
            trial_gap_s=config.trial_gap_s,
            task_file=config.task_file,
            core=config.core,
            provisional=config.provisional,
            progress=bar,
            refine=config.refine,
            refine_enabled=config.refine_enabled,
            arm_compliance=config.arm_compliance,
            arm_angular_compliance=config.arm_angular_compliance,
            jobs=config.jobs,
        )
        bar.done()
    except (ArchiveError, OSError) as e:
        print(f"propid identify: error: {e}", file=sys.stderr)
        return 2
    if not out["n_trials"]:
        print(
            f"propid identify: error: no {config.source} messages in {config.files}"
            + (f" for rig {config.rig!r}" if config.rig else ""),
            file=sys.stderr,
        )
        return 1
    if config.json:
        print(json.dumps(out))
    else:
        print(f"{out['n_samples']} samples in {out['n_trials']} trial(s) from {out['files']}")
        print()
        print(format_trials(out))
    return 0

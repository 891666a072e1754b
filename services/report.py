"""``propid report FILE… --out DIR``: the paper's evidence (Table 1, Figs. 5–8) for an archive,
per trial.

Reads the archive offline as ``propid identify --json`` does (``samples_from_archive``, split
into trials by ``trial_gap_s`` as the live segmenter splits them, ``identify`` per trial),
refines each trial's estimates jointly (core/refine.py) and writes into ``out``: ``report.md``,
a self-contained ``report.html`` (figures embedded as base64 PNG) and the figures as PNG files
(``trial<K>_`` before each name when the archive holds several trials). The report opens with
a summary over trials (mean, std and spread of each property; errors against the truth when
recorded), then one section per trial:

- Table 1: per property (mm; slope dimensionless) the truth when the archive has it
  (``sim/truth``), the chained estimate ± std and its error, the refined one, and the paper's
  own Table 1 rows for the reference rig;
- ``fig5_trajectory.png``: the tip trajectory with the peg drawn at 1 s intervals and the true
  and estimated table and hole outlines;
- ``fig6_subtask2.png`` … (one per estimating subtask): R² (or σ) of that subtask's window
  test and the window estimates over time, with the automatic, switch and true segments
  shaded;
- ``timeline.png``: all seven subtasks, automatic / switch / truth;
- the boundary delays (automatic, decided, switch) against the truth, when recorded.

No Zenoh session. matplotlib with the Agg backend (services/report_figs.py). Exit 2 for a
missing or non-MCAP file, 1 for an MCAP file without propid samples.
"""

from __future__ import annotations

import base64
import enum
import html
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from propid import __version__
from propid.core.errors import ConfigError
from propid.core.eval import scoring
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.identify import IdentifyResult, identify
from propid.core.ident.refine import RefineConfig
from propid.core.model.properties import PROPERTY_KEYS, Geometry
from propid.core.model.task import load_task
from propid.core.stream.trials import split_trials

from .config import register_section


@dataclass
class Config:
    """``files``: MCAP files or folders; ``out``: output folder (created); ``source``:
    "sample" (the recorded 50 Hz samples) or "raw" (re-decimated); ``rig``: one rig's keys
    (None = any); ``refine``: add the joint refinement; ``compliance`` (m/N) and
    ``angular_compliance`` (rad/(N·m)): the arm's, for the refinement (None = the rig's,
    from the archive's metadata, as ``propid identify`` takes it; 0 = off); ``trial_gap_s``:
    s of source time without samples that start a new trial (as the segmenter's)."""

    files: list[str] = field(default_factory=list)
    out: str = "report"
    source: str = "sample"
    rig: str | None = None
    refine: bool = True
    compliance: float | None = None
    angular_compliance: float | None = None
    trial_gap_s: float = 0.5

    def __post_init__(self) -> None:
        if not (isinstance(self.trial_gap_s, int | float) and self.trial_gap_s > 0):
            raise ConfigError("report.trial_gap_s", "a positive number (s)", self.trial_gap_s)
        if not isinstance(self.files, list) or not all(
            isinstance(f, str | Path) for f in self.files
        ):
            raise ConfigError("report.files", "a list of MCAP files or folders", self.files)
        if not isinstance(self.out, str | Path) or not str(self.out):
            raise ConfigError("report.out", "an output folder path", self.out)
        if self.source not in ("sample", "raw"):
            raise ConfigError("report.source", "'sample' or 'raw'", self.source)
        RefineConfig(
            compliance=self.compliance or 0.0, angular_compliance=self.angular_compliance or 0.0
        )


register_section("report", Config)


def _mm(key: str) -> float:
    return 1.0 if key == "table_slope" else 1e3


# ------------------------------------------------------------------------------ loading


@dataclass
class ReportData:
    """Everything the report shows (SI), built by :func:`analyse`."""

    samples: list[Any]
    result: IdentifyResult
    refined: dict[str, dict[str, Any]]
    truth: Geometry | None
    truth_runs: list[scoring.Run]
    presses: list[int]
    config: Config
    seg_config: SegmenterConfig = field(default_factory=SegmenterConfig)
    trial: int = 0

    @property
    def label(self) -> str:
        """``trial K`` for titles."""
        return f"trial {self.trial}"

    @property
    def span_s(self) -> tuple[float, float]:
        """Source time (s) of the trial's first and last sample."""
        if not self.samples:
            return (0.0, 0.0)
        return (self.samples[0].stamp_ns / 1e9, self.samples[-1].stamp_ns / 1e9)


def truth_labels(paths: list[Any], rig: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(stamps_ns, subtask labels) of every ``sim/truth`` step in the archive (empty if none)."""
    from propid.core.stream import messages as codec

    from .archive import iter_messages

    st, lb = [], []
    for m in iter_messages(paths):
        parts = m.topic.split("/", 2)
        if len(parts) != 3 or parts[2] != "sim/truth" or (rig is not None and parts[1] != rig):
            continue
        try:
            tb = codec.decode_truth_block(m.data)
        except Exception:  # noqa: BLE001 - an undecodable block is skipped, as in replay
            continue
        st.append(tb.stamp_ns + tb.period_ns * np.arange(tb.n, dtype=np.int64))
        lb.append(tb.subtask)
    if not st:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    stamps, labels = np.concatenate(st), np.concatenate(lb)
    order = np.argsort(stamps, kind="stable")
    return stamps[order], labels[order]


def analyse(config: Config) -> list[ReportData]:
    """Per trial: identify (same path as ``propid identify --json``), refine, read the truth
    (that trial's geometry and subtask labels) and the operator's switch."""
    from .identify_cmd import archived_common
    from .replay import samples_from_archive, truth_at, truths_from_archive
    from .rig import rig_refine_config, rig_segmenter_config

    source: Literal["sample", "raw"] = "raw" if config.source == "raw" else "sample"
    samples = list(samples_from_archive(config.files, source, rig=config.rig))
    rig_common = archived_common(config.files)
    seg = rig_segmenter_config(
        SegmenterConfig(), rig_common, config.compliance, config.angular_compliance
    )
    rc = rig_refine_config(
        RefineConfig(window=seg.window, boundary_guard=seg.boundary_guard),
        rig_common,
        config.compliance,
        config.angular_compliance,
    )
    truths = truths_from_archive(config.files, rig=config.rig)
    stamps, labels = truth_labels(config.files, config.rig)
    out = []
    gap_ns = int(round(config.trial_gap_s * 1e9))
    for k, chunk in enumerate(split_trials(samples, gap_ns)):
        # the segmenter's own recorder (the samples it consumed: an outlier it dropped is
        # not among them) and its anchored start, as identify and the live service refine
        result = identify(chunk, config=seg, keep_states=True, refine=rc if config.refine else None)
        refined = result.refined.estimates if result.refined is not None else {}
        t0, t1 = chunk[0].stamp_ns, chunk[-1].stamp_ns
        inside = (stamps >= t0) & (stamps <= t1)
        runs = scoring.label_runs(stamps[inside], labels[inside])
        presses = scoring.switch_presses([s.stamp_ns for s in chunk], [s.switch for s in chunk])
        truth = truth_at(truths, t0)
        out.append(ReportData(chunk, result, refined, truth, runs, presses, config, seg, k))
    return out


# ------------------------------------------------------------------------------ table 1


def table1_rows(data: ReportData) -> list[dict[str, Any]]:
    """One row per property (report units): truth, chained and refined value/std/error,
    the paper's measured and estimated values."""
    truth = data.truth.as_properties() if data.truth is not None else {}
    rows = []
    for k in PROPERTY_KEYS:
        f = _mm(k)
        row: dict[str, Any] = {"property": k, "unit": "slope" if k == "table_slope" else "mm"}
        row["truth"] = truth[k] * f if k in truth else None
        for name, est in (("chained", data.result.estimates), ("refined", data.refined)):
            e = est.get(k)
            v = None if e is None or e.get("value") is None else e["value"] * f
            s = None if e is None or e.get("std") is None else e["std"] * f
            row[name] = v
            row[f"{name}_std"] = s
            row[f"{name}_error"] = None if v is None or row["truth"] is None else v - row["truth"]
        paper = scoring.PAPER_TABLE1.get(k)
        row["paper_measured"], row["paper_estimated"] = paper if paper else (None, None)
        rows.append(row)
    return rows


def _f(v: float | None, nd: int = 3) -> str:
    return "—" if v is None or not math.isfinite(v) else f"{v:.{nd}f}"


def table1_markdown(rows: list[dict[str, Any]]) -> str:
    head = ("| property | unit | truth | chained ± std | error | refined ± std | error "
            "| paper measured | paper estimated |")  # fmt: skip
    lines = [head, "|" + "---|" * 9]
    for r in rows:
        lines.append(
            f"| {r['property']} | {r['unit']} | {_f(r['truth'])} "
            f"| {_f(r['chained'])} ± {_f(r['chained_std'])} | {_f(r['chained_error'])} "
            f"| {_f(r['refined'])} ± {_f(r['refined_std'])} | {_f(r['refined_error'])} "
            f"| {_f(r['paper_measured'], 2)} | {_f(r['paper_estimated'], 2)} |"
        )
    return "\n".join(lines)


# ------------------------------------------------------------------------------ output


def _final(data: ReportData, key: str) -> dict[str, Any] | None:
    """The estimate ``identify`` reports: the refined one where it exists, else chained."""
    e = data.refined.get(key)
    if e is None or e.get("value") is None:
        e = data.result.estimates.get(key)
    return e if e is not None and e.get("value") is not None else None


def summary_rows(trials: list[ReportData]) -> list[dict[str, Any]]:
    """Per property over trials (report units): ``n`` trials with a value, ``mean``, ``std``
    (sample std, 0 for one trial), ``spread`` (max − min), and against each trial's truth
    ``mean_error`` and ``max_abs_error`` (None without truth)."""
    rows = []
    for k in PROPERTY_KEYS:
        f = _mm(k)
        vals, errs = [], []
        for d in trials:
            e = _final(d, k)
            if e is None:
                continue
            vals.append(e["value"] * f)
            if d.truth is not None:
                errs.append((e["value"] - d.truth.as_properties()[k]) * f)
        v = np.array(vals)
        rows.append(
            {
                "property": k,
                "unit": "slope" if k == "table_slope" else "mm",
                "n": len(vals),
                "mean": float(v.mean()) if len(v) else None,
                "std": float(v.std(ddof=1)) if len(v) > 1 else (0.0 if len(v) else None),
                "spread": float(v.max() - v.min()) if len(v) else None,
                "mean_error": float(np.mean(errs)) if errs else None,
                "max_abs_error": float(np.max(np.abs(errs))) if errs else None,
            }
        )
    return rows


_SUMMARY_HEAD = ("property", "unit", "trials", "mean", "std", "spread", "mean error",
                 "max abs error")  # fmt: skip
_TABLE1_HEAD = ("property", "unit", "truth", "chained", "± std", "error", "refined", "± std",
                "error", "paper measured", "paper estimated")  # fmt: skip
_DELAY_HEAD = ("boundary", "automatic", "decided", "switch")


def _summary_cells(r: dict[str, Any]) -> list[str]:
    return [r["property"], r["unit"], str(r["n"]), _f(r["mean"]), _f(r["std"]),
            _f(r["spread"]), _f(r["mean_error"]), _f(r["max_abs_error"])]  # fmt: skip


def _table1_cells(r: dict[str, Any]) -> list[str]:
    return [r["property"], r["unit"], _f(r["truth"]), _f(r["chained"]), _f(r["chained_std"]),
            _f(r["chained_error"]), _f(r["refined"]), _f(r["refined_std"]),
            _f(r["refined_error"]), _f(r["paper_measured"], 2),
            _f(r["paper_estimated"], 2)]  # fmt: skip


def delay_rows(data: ReportData) -> list[list[str]]:
    """Boundary delays (ms, found − true) of one trial: automatic (located in hindsight),
    decided (the live switch of state), the operator's switch; [] without truth."""
    if not data.truth_runs:
        return []
    end = data.samples[-1].stamp_ns if data.samples else 0
    auto = scoring.interval_runs(data.result.intervals, end)
    decided = {
        (e.subtask, e.stamp_ns): e.detected_ns for e in data.result.events if e.kind == "enter"
    }
    rows = []
    for d in scoring.boundary_delays(data.truth_runs, auto, data.presses):
        a = "missed" if d.auto_delay_ns is None else f"{d.auto_delay_ns / 1e6:.0f}"
        dn = decided.get((d.to_subtask, d.auto_ns)) if d.auto_ns is not None else None
        c = "—" if dn is None else f"{(dn - d.truth_ns) / 1e6:.0f}"
        s = "—" if d.switch_delay_ns is None else f"{d.switch_delay_ns / 1e6:.0f}"
        rows.append([f"{d.from_subtask}→{d.to_subtask}", a, c, s])
    return rows


def _md_table(head: tuple[str, ...], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + [
        "| " + " | ".join(r) + " |" for r in rows
    ]


def _html_table(head: tuple[str, ...], rows: list[list[str]]) -> str:
    th = "".join(f"<th>{html.escape(h)}</th>" for h in head)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>" for r in rows
    )
    return f"<table border=1 cellpadding=3><tr>{th}</tr>{body}</table>"


def _json_value(v: Any) -> Any:
    """JSON for what ``json`` cannot write as it is: enums by value, numpy scalars as
    numbers, paths and the rest as text."""
    if isinstance(v, enum.Enum):
        return v.value
    if isinstance(v, np.generic):
        return v.item()
    return str(v)


def _figures(data: ReportData, prefix: str) -> dict[str, bytes]:
    from . import report_figs as rf

    figs = {f"{prefix}fig5_trajectory.png": rf.fig_trajectory(data)}
    for spec in load_task(None).subtasks:
        if spec.fitted:
            name = f"{prefix}fig{4 + spec.index}_subtask{spec.index}.png"
            figs[name] = rf.fig_subtask(data, spec.index)
    figs[f"{prefix}timeline.png"] = rf.fig_timeline(data)
    return figs


_NOTE = ("Chained: the segmenter's per-subtask estimates (paper §III-A). Refined: joint least "
         "squares over all accepted samples of all subtasks (core/ident/refine.py), "
         "compensating the rig's arm compliance where the archive records it. The live system "
         "and `propid identify --json` report the refined value where the refinement "
         "succeeded, else the chained one.")  # fmt: skip
_DELAY_NOTE = ("Automatic: the segmenter's boundary, located in hindsight "
               "(core/ident/boundary.py); decided: when its live state switched; switch: the "
               "operator's press.")  # fmt: skip
_SUMMARY_NOTE = ("Over trials, of the value `propid identify` reports (refined, else "
                 "chained); std is the sample standard deviation, spread max − min; errors "
                 "against each trial's own truth.")  # fmt: skip


def _trial_section(d: ReportData, several: bool) -> tuple[list[str], str, dict[str, bytes], list]:
    """One trial's markdown lines, HTML, figures and Table 1 rows."""
    prefix = f"trial{d.trial}_" if several else ""
    figs = _figures(d, prefix)
    rows = table1_rows(d)
    t0, t1 = d.span_s
    bad = d.result.bad_counts or "none"
    title = f"Trial {d.trial} ({t0:.3f}–{t1:.3f} s, {len(d.samples)} samples, bad input {bad})"
    md = [f"## {title}", "", "### Table 1: properties", "", table1_markdown(rows), "", _NOTE, ""]
    page = [
        f"<h2>{html.escape(title)}</h2><h3>Table 1: properties</h3>",
        _html_table(_TABLE1_HEAD, [_table1_cells(r) for r in rows]),
        f"<p>{html.escape(_NOTE)}</p>",
    ]
    delays = delay_rows(d)
    if delays:
        md += ["### Boundary delays (ms, found − true)", "", _DELAY_NOTE, ""]
        md += _md_table(_DELAY_HEAD, delays) + [""]
        page.append(f"<h3>Boundary delays (ms, found − true)</h3><p>{html.escape(_DELAY_NOTE)}</p>")
        page.append(_html_table(_DELAY_HEAD, delays))
    md += ["### Figures", ""] + [f"![{n}]({n})" for n in figs] + [""]
    page.append("<h3>Figures</h3>")
    for n, b in figs.items():
        page.append(
            f'<p><img alt="{n}" src="data:image/png;base64,{base64.b64encode(b).decode()}"></p>'
        )
    return md, "".join(page), figs, rows


def build(trials: list[ReportData]) -> tuple[str, str, dict[str, bytes], list[list[dict]]]:
    """(markdown, html, {figure file: PNG}, Table 1 rows per trial)."""
    import matplotlib

    matplotlib.use("Agg")
    first = trials[0]
    n_samples = sum(len(d.samples) for d in trials)
    truth = "yes" if first.truth is not None else "no (real rig)"
    files = ", ".join(map(str, first.config.files))
    intro = (
        f"propid {__version__}; files: {files}; {len(trials)} trial(s), {n_samples} samples; "
        f"truth: {truth}"
    )
    summary = [_summary_cells(r) for r in summary_rows(trials)]
    md = ["# propid report", "", intro, "", "## Summary over trials", "", _SUMMARY_NOTE, ""]
    md += _md_table(_SUMMARY_HEAD, summary) + [""]
    page = [
        f"<h1>propid report</h1><p>{html.escape(intro)}</p><h2>Summary over trials</h2>",
        f"<p>{html.escape(_SUMMARY_NOTE)}</p>{_html_table(_SUMMARY_HEAD, summary)}",
    ]
    figs: dict[str, bytes] = {}
    all_rows = []
    for d in trials:
        t_md, t_html, t_figs, rows = _trial_section(d, len(trials) > 1)
        md += t_md
        page.append(t_html)
        figs.update(t_figs)
        all_rows.append(rows)
    cfg = {"report": asdict(first.config), "segmenter": asdict(first.seg_config)}
    cfg_text = json.dumps(cfg, indent=1, default=_json_value)
    md += ["## Configuration", "", "```json", cfg_text, "```", ""]
    page.append(f"<h2>Configuration</h2><pre>{html.escape(cfg_text)}</pre>")
    head = "<!doctype html><html><head><meta charset='utf-8'><title>propid report</title></head>"
    return "\n".join(md), head + "<body>" + "".join(page) + "</body></html>", figs, all_rows


def main(config: Config) -> int:
    """Write the report; 0 on success, 2 for a missing or non-MCAP file, 1 when the archive
    has no propid samples."""
    import sys

    from .inputs import InputError, archive_inputs, require_propid_data

    try:
        require_propid_data(archive_inputs(config.files))
    except InputError as e:
        print(f"propid report: error: {e}", file=sys.stderr)
        return e.rc
    trials = analyse(config)
    if not trials:
        print(f"propid report: error: no {config.source} messages in {config.files}",
              file=sys.stderr)  # fmt: skip
        return 1
    markdown, page, figs, _ = build(trials)
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, png in figs.items():
        (out / name).write_bytes(png)
    (out / "report.md").write_text(markdown, encoding="utf-8")
    (out / "report.html").write_text(page, encoding="utf-8")
    print(f"propid report: {len(trials)} trial(s); wrote {out / 'report.md'}, "
          f"{out / 'report.html'}, {len(figs)} figures")  # fmt: skip
    return 0

"""``propid report FILE… --out DIR``: the paper's evidence (Table 1, Figs. 5–8) for an archive.

Reads the archive offline exactly as ``propid identify --json`` does
(``samples_from_archive`` + ``identify``), refines the estimates jointly (core/refine.py)
and writes into ``out``: ``report.md``, a self-contained ``report.html`` (figures embedded as
base64 PNG) and the figures as PNG files:

- Table 1: per property (mm; slope dimensionless) the truth when the archive has it
  (``sim/truth``), the chained estimate ± std and its error, the refined one, and the paper's
  own Table 1 rows for the reference rig;
- ``fig5_trajectory.png``: the tip trajectory with the peg drawn at 1 s intervals and the true
  and estimated table and hole outlines;
- ``fig6_subtask2.png`` … (one per estimating subtask): R² (or σ) of that subtask's window
  test and the window estimates over time, with the automatic, switch and true segments
  shaded;
- ``timeline.png``: all seven subtasks, automatic / switch / truth.

No Zenoh session. matplotlib with the Agg backend.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from propid import __version__
from propid.core.errors import ConfigError
from propid.core.eval import scoring
from propid.core.ident.config import SegmenterConfig
from propid.core.ident.identify import IdentifyResult, identify
from propid.core.ident.refine import RefineConfig, refine
from propid.core.model.properties import PROPERTY_KEYS, SUBTASKS, Geometry
from propid.core.model.task import load_task

from .config import register_section


@dataclass
class Config:
    """``files``: MCAP files or folders; ``out``: output folder (created); ``source``:
    "sample" (the recorded 50 Hz samples) or "raw" (re-decimated); ``rig``: one rig's keys
    (None = any); ``refine``: add the joint refinement; ``compliance`` (m/N) and
    ``angular_compliance`` (rad/(N·m)): the arm's, for the refinement (None = the rig's,
    from the archive's metadata, as ``propid identify`` takes it; 0 = off)."""

    files: list[str] = field(default_factory=list)
    out: str = "report"
    source: str = "sample"
    rig: str | None = None
    refine: bool = True
    compliance: float | None = None
    angular_compliance: float | None = None

    def __post_init__(self) -> None:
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

_SEG_COLORS = ("#bbbbbb", "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")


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


def analyse(config: Config) -> ReportData:
    """Identify (same path as ``propid identify --json``), refine, read truth and switch."""
    from .identify_cmd import archived_common
    from .replay import samples_from_archive, truth_from_archive
    from .rig import rig_refine_config, rig_segmenter_config

    samples = list(samples_from_archive(config.files, config.source, rig=config.rig))
    rig_common = archived_common(config.files)
    seg = rig_segmenter_config(
        SegmenterConfig(), rig_common, config.compliance, config.angular_compliance
    )
    result = identify(samples, config=seg, keep_states=True)
    refined: dict[str, dict[str, Any]] = {}
    if config.refine and samples:
        rc = rig_refine_config(
            RefineConfig(window=seg.window, boundary_guard=seg.boundary_guard),
            rig_common,
            config.compliance,
            config.angular_compliance,
        )
        refined = refine(samples, result, config=rc).estimates
    truth = truth_from_archive(config.files, rig=config.rig)
    stamps, labels = truth_labels(config.files, config.rig)
    runs = scoring.label_runs(stamps, labels)
    presses = scoring.switch_presses([s.stamp_ns for s in samples], [s.switch for s in samples])
    return ReportData(samples, result, refined, truth, runs, presses, config, seg)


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


# ------------------------------------------------------------------------------ figures


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return buf.getvalue()


def _outline(g: dict[str, float], x0: float, x1: float) -> tuple[list[float], list[float]]:
    """Table line with the hole cut in it (m): left table, left wall, bottom, right wall."""
    m, b0 = g["table_slope"], g["table_offset"]
    al, be, rho = g["hole_corner_x"], g["hole_corner_y"], g["hole_right_wall"]
    d = g.get("hole_depth", 0.025)
    k = math.sqrt(1 + m * m)
    nx, ny = -m / k, 1 / k
    xr = (rho - m * b0) / (1 + m * m)
    yr = m * xr + b0
    xs = [x0, al, al - d * nx, xr - d * nx, xr, x1]
    ys = [m * x0 + b0, be, be - d * ny, yr - d * ny, yr, m * x1 + b0]
    return xs, ys


def _values(est: dict[str, dict[str, Any]]) -> dict[str, float]:
    return {k: e["value"] for k, e in est.items() if e.get("value") is not None}


def fig_trajectory(data: ReportData) -> bytes:
    """Fig. 5: tip trajectory, the peg every 1 s, true and estimated outlines (mm)."""
    import matplotlib.pyplot as plt

    s = data.samples
    x = np.array([p.x for p in s]) * 1e3
    y = np.array([p.y for p in s]) * 1e3
    fig, ax = plt.subplots(figsize=(7, 5))
    ax.plot(x, y, lw=0.8, color="0.3", label="tip")
    est = _values(data.refined) or _values(data.result.estimates)
    true = data.truth.as_properties() if data.truth is not None else {}
    dims = {k: est.get(k, true.get(k)) for k in ("peg_width", "peg_length")}
    if s and None not in dims.values():
        w, length = dims["peg_width"], dims["peg_length"]
        t0 = s[0].stamp_ns
        next_t = t0
        corners = np.array([[-w / 2, 0], [w / 2, 0], [w / 2, -length], [-w / 2, -length],
                            [-w / 2, 0]])  # fmt: skip
        for p in s:
            if p.stamp_ns < next_t:
                continue
            next_t += 1_000_000_000
            c, sn = math.cos(p.theta), math.sin(p.theta)
            px = p.x + corners[:, 0] * c - corners[:, 1] * sn
            py = p.y + corners[:, 0] * sn + corners[:, 1] * c
            ax.plot(px * 1e3, py * 1e3, color="tab:blue", lw=0.7, alpha=0.6)
    x0, x1 = (float(x.min()) / 1e3 - 0.01, float(x.max()) / 1e3 + 0.01) if s else (0.0, 0.1)
    need = ("table_slope", "table_offset", "hole_corner_x", "hole_corner_y", "hole_right_wall")
    for g, style, name in ((true, "--", "true"), (est, "-", "estimated")):
        if all(k in g for k in need):
            gx = dict(g)
            gx.setdefault("hole_depth", true.get("hole_depth", 0.025))
            ox, oy = _outline(gx, x0, x1)
            ax.plot(np.array(ox) * 1e3, np.array(oy) * 1e3, style, color="k" if name == "true"
                    else "tab:red", lw=1.2, label=f"{name} table and hole")  # fmt: skip
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title("Fig. 5: trajectory, peg at 1 s intervals")
    ax.legend(loc="upper right", fontsize=8)
    return _png(fig)


def _segments(data: ReportData) -> dict[str, list[scoring.Run]]:
    end = data.samples[-1].stamp_ns if data.samples else 0
    out = {"automatic": scoring.interval_runs(data.result.intervals, end)}
    if data.truth_runs:
        out["switch"] = scoring.switch_runs(data.presses, data.truth_runs)
        out["truth"] = data.truth_runs
    return out


def _shade(ax: Any, segs: dict[str, list[scoring.Run]], sub: int, t0: int) -> None:
    bands = {"automatic": (0.0, 1.0, "tab:green", 0.12), "switch": (0.92, 1.0, "tab:orange", 0.6),
             "truth": (0.84, 0.92, "k", 0.4)}  # fmt: skip
    for name, runs in segs.items():
        lo, hi, color, alpha = bands[name]
        first = True
        for lab, a, b in runs:
            if lab == sub:
                ax.axvspan((a - t0) / 1e9, (b - t0) / 1e9, lo, hi, color=color, alpha=alpha,
                           lw=0, label=name if first else None)  # fmt: skip
                first = False


def fig_subtask(data: ReportData, sub: int) -> bytes:
    """Figs. 6–8: the subtask's window test (R² or σ) and its window estimates over time."""
    import matplotlib.pyplot as plt

    t0 = data.samples[0].stamp_ns if data.samples else 0
    states = data.result.states or []
    t, r2, sig, west = [], [], [], {}
    for st in states:
        if st.skipped:
            continue
        d = st.to_dict()
        for h in d["hypotheses"]:
            if h["subtask"] != sub or h["kind"] not in ("fit", "single"):
                continue
            tt = (st.stamp_ns - t0) / 1e9
            t.append(tt)
            r2.append(h["r2"] if h["r2"] is not None else math.nan)
            sig.append(h["sigma"] * 1e3 if h["sigma"] is not None else math.nan)
            for k, v in h["window_estimate"].items():
                west.setdefault(k, ([], []))
                west[k][0].append(tt)
                west[k][1].append(v * _mm(k) if v is not None else math.nan)
            break
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    spec = load_task(None).subtasks[sub - 1]
    single = all(c.value in ("peg_corner_on_right_wall", "peg_corner_on_bottom")
                 for c in spec.fitted)  # fmt: skip
    if single:
        a1.plot(t, sig, ".", ms=2, color="tab:blue")
        a1.axhline(data.seg_config.beta_sigma * 1e3, color="r", lw=0.8, label="β_σ")
        a1.set_ylabel("window σ (mm)")
        a1.set_yscale("log")
    else:
        a1.plot(t, r2, ".", ms=2, color="tab:blue")
        a1.axhline(data.seg_config.alpha_r, color="r", lw=0.8, label="α_R")
        a1.set_ylabel("R²")
        a1.set_ylim(0.9, 1.001)
    segs = _segments(data)
    _shade(a1, segs, sub, t0)
    a1.legend(loc="lower right", fontsize=7)
    truth = data.truth.as_properties() if data.truth is not None else {}
    for i, (k, (tk, vk)) in enumerate(west.items()):
        vk_a = np.array(vk)
        ref = truth.get(k, float(np.nanmedian(vk_a)) if vk_a.size else 0.0) * _mm(k)
        color = f"C{i}"
        a2.plot(
            tk,
            vk_a - ref,
            ".",
            ms=2,
            color=color,
            label=f"{k} − {'truth' if k in truth else 'median'}",
        )
    a2.set_ylim(-3, 3)
    a2.set_ylabel("window estimate − truth (mm)")
    a2.set_xlabel("time (s)")
    _shade(a2, segs, sub, t0)
    a2.legend(loc="lower right", fontsize=7)
    a1.set_title(f"subtask {sub} ({SUBTASKS[sub - 1]}): window test and estimates")
    return _png(fig)


def fig_timeline(data: ReportData) -> bytes:
    """All seven subtasks over time: automatic, switch, truth."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    t0 = data.samples[0].stamp_ns if data.samples else 0
    segs = _segments(data)
    fig, ax = plt.subplots(figsize=(9, 2.2))
    names = ["truth", "switch", "automatic"]
    for row, name in enumerate(names):
        for lab, a, b in segs.get(name, []):
            ax.broken_barh([((a - t0) / 1e9, (b - a) / 1e9)], (row - 0.4, 0.8),
                           color=_SEG_COLORS[(lab - 1) % 7])  # fmt: skip
    ax.set_yticks(range(3), names)
    ax.set_xlabel("time (s)")
    ax.legend(
        handles=[
            Patch(color=_SEG_COLORS[i], label=f"{i + 1} {n}") for i, n in enumerate(SUBTASKS)
        ],  # fmt: skip
        ncol=7,
        fontsize=7,
        loc="upper center",
        bbox_to_anchor=(0.5, 1.35),
    )
    return _png(fig)


# ------------------------------------------------------------------------------ output


def build(data: ReportData) -> tuple[str, str, dict[str, bytes], list[dict[str, Any]]]:
    """(markdown, html, {figure file: PNG}, table rows)."""
    import matplotlib

    matplotlib.use("Agg")
    figs = {"fig5_trajectory.png": fig_trajectory(data)}
    for spec in load_task(None).subtasks:
        if spec.fitted:
            figs[f"fig{4 + spec.index}_subtask{spec.index}.png"] = fig_subtask(data, spec.index)
    figs["timeline.png"] = fig_timeline(data)
    rows = table1_rows(data)
    cfg = {"report": {k: v for k, v in asdict(data.config).items()},
           "segmenter": {k: str(v) for k, v in asdict(data.seg_config).items()}}  # fmt: skip
    delays = []
    if data.truth_runs:
        end = data.samples[-1].stamp_ns if data.samples else 0
        auto = scoring.interval_runs(data.result.intervals, end)
        decided = {
            (e.subtask, e.stamp_ns): e.detected_ns for e in data.result.events if e.kind == "enter"
        }
        for d in scoring.boundary_delays(data.truth_runs, auto, data.presses):
            a = "missed" if d.auto_delay_ns is None else f"{d.auto_delay_ns / 1e6:.0f}"
            dn = decided.get((d.to_subtask, d.auto_ns)) if d.auto_ns is not None else None
            c = "—" if dn is None else f"{(dn - d.truth_ns) / 1e6:.0f}"
            s = "—" if d.switch_delay_ns is None else f"{d.switch_delay_ns / 1e6:.0f}"
            delays.append(f"| {d.from_subtask}→{d.to_subtask} | {a} | {c} | {s} |")
    md = [
        "# propid report",
        "",
        f"propid {__version__}; files: {', '.join(map(str, data.config.files))}; "
        f"{len(data.samples)} samples; bad input {data.result.bad_counts}; truth: "
        f"{'yes' if data.truth is not None else 'no (real rig)'}",
        "",
        "## Table 1: properties",
        "",
        table1_markdown(rows),
        "",
        "Chained: the segmenter's per-subtask estimates (paper §III-A). Refined: joint least "
        "squares over all accepted samples of all subtasks (core/refine.py), compensating the "
        "rig's arm compliance where the archive records it. The live system and `propid "
        "identify --json` report the refined value where the refinement succeeded, else the "
        "chained one.",
        "",
    ]
    if delays:
        md += ["## Boundary delays (ms, found − true)", "",
               "Automatic: the segmenter's boundary, located in hindsight (core/boundary.py); "
               "decided: when its live state switched; switch: the operator's press.", "",
               "| boundary | automatic | decided | switch |", "|---|---|---|---|", *delays,
               ""]  # fmt: skip
    md += ["## Figures", ""] + [f"![{n}]({n})" for n in figs]
    md += ["", "## Configuration", "", "```json", json.dumps(cfg, indent=1, default=str), "```", ""]
    markdown = "\n".join(md)
    body = []
    for line in md:
        if line.startswith("!["):
            name = line[line.index("(") + 1 : -1]
            b64 = base64.b64encode(figs[name]).decode()
            body.append(f'<p><img alt="{name}" src="data:image/png;base64,{b64}"></p>')
    table_html = "<table border=1 cellpadding=3><tr>" + "".join(
        f"<th>{h}</th>" for h in ("property", "unit", "truth", "chained", "± std", "error",
                                  "refined", "± std", "error", "paper measured",
                                  "paper estimated")) + "</tr>"  # fmt: skip
    for r in rows:
        cells = [r["property"], r["unit"], _f(r["truth"]), _f(r["chained"]),
                 _f(r["chained_std"]), _f(r["chained_error"]), _f(r["refined"]),
                 _f(r["refined_std"]), _f(r["refined_error"]), _f(r["paper_measured"], 2),
                 _f(r["paper_estimated"], 2)]  # fmt: skip
        table_html += "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in cells) + "</tr>"
    table_html += "</table>"
    page = (
        "<!doctype html><html><head><meta charset='utf-8'><title>propid report</title></head>"
        f"<body><h1>propid report</h1><p>{html.escape(md[2])}</p><h2>Table 1</h2>{table_html}"
        f"<h2>Figures</h2>{''.join(body)}<h2>Configuration</h2><pre>"
        f"{html.escape(json.dumps(cfg, indent=1, default=str))}</pre></body></html>"
    )
    return markdown, page, figs, rows


def main(config: Config) -> int:
    """Write the report; 0 on success, 2 when the archive has no samples."""
    import sys

    data = analyse(config)
    if not data.samples:
        print(f"propid report: no {config.source} messages in {config.files}", file=sys.stderr)
        return 2
    markdown, page, figs, _ = build(data)
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, png in figs.items():
        (out / name).write_bytes(png)
    (out / "report.md").write_text(markdown, encoding="utf-8")
    (out / "report.html").write_text(page, encoding="utf-8")
    print(f"propid report: wrote {out / 'report.md'}, {out / 'report.html'}, {len(figs)} figures")
    return 0

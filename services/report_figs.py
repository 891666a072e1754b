"""The report's figures (matplotlib, Agg): Fig. 5 trajectory, Figs. 6–8 per estimating
subtask, the subtask timeline — each for one trial (:class:`report.ReportData`), as PNG bytes.
Lengths in mm; the table slope (dimensionless) on its own axis."""

from __future__ import annotations

import io
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from propid.core.eval import scoring
from propid.core.model.properties import SUBTASKS
from propid.core.model.task import load_task

if TYPE_CHECKING:
    from .report import ReportData

_SEG_COLORS = ("#bbbbbb", "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b")
#: legends sit outside the axes, right of the data they label
_OUTSIDE = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "fontsize": 7}


def _mm(key: str) -> float:
    return 1.0 if key == "table_slope" else 1e3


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
    w, length = dims["peg_width"], dims["peg_length"]
    if s and w is not None and length is not None:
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
    ax.set_title(f"Fig. 5 ({data.label}): trajectory, peg at 1 s intervals")
    ax.legend(**_OUTSIDE)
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
    t: list[float] = []
    r2: list[float] = []
    sig: list[float] = []
    west: dict[str, tuple[list[float], list[float]]] = {}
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
    a1.legend(**_OUTSIDE)
    _window_estimates(a2, west, data)
    a2.set_xlabel("time (s)")
    _shade(a2, segs, sub, t0)
    a1.set_title(f"{data.label}, subtask {sub} ({SUBTASKS[sub - 1]}): window test and estimates")
    return _png(fig)


def _window_estimates(ax: Any, west: dict[str, tuple[list, list]], data: ReportData) -> None:
    """Window estimates − truth (or − median): lengths in mm on ``ax``, the slope
    (dimensionless) on a right-hand axis of its own; one legend outside for both."""
    truth = data.truth.as_properties() if data.truth is not None else {}
    slope_ax = ax.twinx() if "table_slope" in west else None
    handles = []
    for i, (k, (tk, vk)) in enumerate(west.items()):
        vk_a = np.array(vk)
        ref = truth.get(k, float(np.nanmedian(vk_a)) if vk_a.size else 0.0) * _mm(k)
        target = slope_ax if k == "table_slope" and slope_ax is not None else ax
        label = f"{k} − {'truth' if k in truth else 'median'}"
        handles += target.plot(tk, vk_a - ref, ".", ms=2, color=f"C{i}", label=label)
    ax.set_ylim(-3, 3)
    ax.set_ylabel("length estimate − truth (mm)")
    if slope_ax is not None:
        slope_ax.set_ylim(-0.03, 0.03)
        slope_ax.set_ylabel("slope estimate − truth (1)")
    if handles:
        ax.legend(handles=handles, **{**_OUTSIDE, "bbox_to_anchor": (1.12, 1.0)})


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
    ax.set_title(f"{data.label}: subtasks over time (automatic, operator's switch, truth)")
    ax.legend(
        handles=[Patch(color=_SEG_COLORS[i], label=f"{i + 1} {n}") for i, n in enumerate(SUBTASKS)],
        ncol=4,
        fontsize=7,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.35),
    )
    return _png(fig)

"""propid report: a short simulated archive → report.md/html and PNG figures whose Table 1
matches ``identify`` on the same archive (the ``propid identify --json`` path)."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from propid.core.ident.identify import identify
from propid.core.sim.operator import OperatorConfig
from propid.core.sim.trial import TrialConfig, run_trial
from propid.core.stream import messages as codec
from propid.core.stream.decimate import Decimator
from propid.services.recorder import ArchiveWriter
from propid.services.replay import samples_from_archive
from propid.services.report import Config, analyse, build, main, summary_rows, table1_rows

#: Rendering the report's figures takes seconds per test: not in the quick dev loop.
pytestmark = pytest.mark.slow

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
RIG = "t"


@pytest.fixture(scope="module")
def archive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One simulated reference trial (no slip) recorded as raw, truth and 50 Hz samples."""
    out = tmp_path_factory.mktemp("archive")
    cfg = TrialConfig(seed=1, operator=OperatorConfig(slip_probability=0.0))
    dec = Decimator()
    w = ArchiveWriter(out, RIG, start_ns=0)
    seq = 0
    try:
        for raw, truth in run_trial(cfg):
            t = raw.stamp_ns + raw.n * raw.period_ns
            w.write(f"propid/{RIG}/teleop/raw", codec.encode_raw_block(raw), t)
            w.write(f"propid/{RIG}/sim/truth", codec.encode_truth_block(truth), t)
            for s in dec.update(raw):
                w.write(f"propid/{RIG}/teleop/sample", codec.encode_sample(s, seq), t)
                seq += 1
    finally:
        w.close()
    return out


def test_report_table_matches_identify_and_figures_are_png(archive: Path, tmp_path: Path) -> None:
    out = tmp_path / "rep"
    assert main(Config(files=[str(archive)], out=str(out))) == 0
    md = (out / "report.md").read_text()
    page = (out / "report.html").read_text()
    assert "Table 1" in md and "data:image/png;base64," in page
    assert "<h3>Boundary delays (ms, found − true)</h3>" in page  # the HTML has the table too
    assert "## Summary over trials" in md and "## Trial 0 " in md
    figs = sorted(out.glob("*.png"))
    names = {p.name for p in figs}
    assert {"fig5_trajectory.png", "fig6_subtask2.png", "fig7_subtask3.png",
            "fig8_subtask4.png", "timeline.png"} <= names  # fmt: skip
    for p in figs:
        data = p.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 1000, p.name
        assert f"]({p.name})" in md
    # Table 1 against identify on the same archive (what `propid identify --json` runs)
    expected = identify(list(samples_from_archive([archive]))).to_dict()["estimates"]
    trials = analyse(Config(files=[str(archive)]))
    assert len(trials) == 1
    rows = {r["property"]: r for r in table1_rows(trials[0])}
    assert set(expected) <= set(rows)
    for k, e in expected.items():
        f = 1.0 if k == "table_slope" else 1e3
        assert math.isclose(rows[k]["chained"], e["value"] * f, rel_tol=1e-12, abs_tol=1e-12)
        assert math.isclose(rows[k]["chained_std"], e["std"] * f, rel_tol=1e-12, abs_tol=1e-12)
        assert rows[k]["truth"] is not None
        assert f"{rows[k]['chained']:.3f}" in md
    assert rows["peg_width"]["paper_measured"] == 12.7


def test_report_without_samples_returns_1(tmp_path: Path) -> None:
    w = ArchiveWriter(tmp_path, RIG, start_ns=0)
    w.write(f"propid/{RIG}/other", b"{}", 1)
    w.close()
    assert main(Config(files=[str(tmp_path)], out=str(tmp_path / "o"))) == 1


def test_config_rejects_bad_values() -> None:
    from propid.core.errors import ConfigError

    with pytest.raises(ConfigError):
        Config(source="bogus")
    with pytest.raises(ConfigError):
        Config(compliance=-1.0)
    with pytest.raises(ConfigError):
        Config(out="")


def test_build_is_deterministic_markdown(archive: Path) -> None:
    data = analyse(Config(files=[str(archive)], source="raw"))
    md1, _, figs, rows = build(data)
    md2, _, _, _ = build(data)
    assert md1 == md2 and len(rows) == 1 and len(rows[0]) == 9 and figs
    # the configuration block keeps numbers as numbers (not "0.99")
    cfg = json.loads(md1.split("```json\n", 1)[1].split("\n```", 1)[0])
    assert cfg["segmenter"]["alpha_r"] == 0.99 and cfg["segmenter"]["window"] == 30
    assert cfg["segmenter"]["test_mode"] == "r2"


def test_several_trials_give_sections_and_a_summary(archive: Path, tmp_path: Path) -> None:
    from dataclasses import replace

    from propid.services.identify_cmd import run_identify

    samples = list(samples_from_archive([archive]))
    span = samples[-1].stamp_ns - samples[0].stamp_ns + 2_000_000_000
    w = ArchiveWriter(tmp_path / "two", RIG, start_ns=0)
    for k in range(2):
        for i, s in enumerate(samples):
            s2 = replace(s, stamp_ns=s.stamp_ns + k * span)
            w.write(f"propid/{RIG}/teleop/sample", codec.encode_sample(s2, i), s2.stamp_ns)
    w.close()
    out = tmp_path / "rep"
    cfg = Config(files=[str(tmp_path / "two")], out=str(out))
    assert main(cfg) == 0
    md = (out / "report.md").read_text()
    assert "## Summary over trials" in md and "## Trial 0 " in md and "## Trial 1 " in md
    names = {p.name for p in out.glob("*.png")}
    assert {"trial0_timeline.png", "trial1_timeline.png", "trial1_fig5_trajectory.png"} <= names
    trials = analyse(cfg)
    summary = {r["property"]: r for r in summary_rows(trials)}
    ident = run_identify([tmp_path / "two"])["trials"]
    for k in ("peg_width", "hole_corner_x"):
        vals = [t["estimates"][k]["value"] * 1e3 for t in ident]
        assert summary[k]["n"] == 2
        assert math.isclose(summary[k]["mean"], sum(vals) / 2, rel_tol=1e-12)
        assert math.isclose(summary[k]["spread"], max(vals) - min(vals), abs_tol=1e-12)
        assert summary[k]["mean_error"] is None  # no truth recorded
    # the timeline has a title; fig6 puts the slope on its own axis (not the mm one)
    page = (out / "report.html").read_text()
    assert "Boundary delays" not in page  # no truth: no delays
    assert page.count("<img ") == len(names)


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _coloured_pixels(png: Path) -> int:
    """Pixels whose colour is saturated (plot lines, shading), not grey text or white."""
    import matplotlib.image as mpimg

    img = mpimg.imread(png)[..., :3]
    spread = img.max(axis=2) - img.min(axis=2)
    return int(np.count_nonzero(spread > 0.3))


@pytest.mark.processes
@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed")
def test_report_html_renders_with_its_figures(archive: Path, tmp_path: Path) -> None:
    """The HTML in headless Chromium (Debian's ``chromium``): it loads and its figures are
    drawn — the screenshot holds the plots' colours, which text alone (or a broken image
    icon) does not."""
    out = tmp_path / "rep"
    assert main(Config(files=[str(archive)], out=str(out))) == 0
    page = out / "report.html"
    n_figs = len(list(out.glob("*.png")))
    shot = tmp_path / "shot.png"
    argv = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
            f"--user-data-dir={tmp_path / 'profile'}"]  # fmt: skip
    dom = subprocess.run(
        [*argv, "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120
    )
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert dom.stdout.count('src="data:image/png;base64,') == n_figs
    assert "Summary over trials" in dom.stdout and "Boundary delays" in dom.stdout
    r = subprocess.run(
        [*argv, "--window-size=1300,5000", f"--screenshot={shot}", page.as_uri()],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0 and shot.is_file(), r.stderr[-2000:]
    # a page of tables and text only (images missing) has next to no saturated pixels
    text_only = tmp_path / "text.html"
    text_only.write_text(page.read_text().split("<h3>Figures</h3>")[0] + "</body></html>")
    shot_text = tmp_path / "text.png"
    subprocess.run(
        [*argv, "--window-size=1300,5000", f"--screenshot={shot_text}", text_only.as_uri()],
        capture_output=True,
        timeout=120,
        check=True,
    )
    with_figs, without = _coloured_pixels(shot), _coloured_pixels(shot_text)
    assert with_figs > 20_000 and without < 1_000, (with_figs, without)

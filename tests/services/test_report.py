"""propid report: a short simulated archive → report.md/html and PNG figures whose Table 1
matches ``identify`` on the same archive (the ``propid identify --json`` path)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from propid.core.ident.identify import identify
from propid.core.sim.operator import OperatorConfig
from propid.core.sim.trial import TrialConfig, run_trial
from propid.core.stream import messages as codec
from propid.core.stream.decimate import Decimator
from propid.services.recorder import ArchiveWriter
from propid.services.replay import samples_from_archive
from propid.services.report import Config, analyse, build, main, table1_rows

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
    rows = {r["property"]: r for r in table1_rows(analyse(Config(files=[str(archive)])))}
    assert set(expected) <= set(rows)
    for k, e in expected.items():
        f = 1.0 if k == "table_slope" else 1e3
        assert math.isclose(rows[k]["chained"], e["value"] * f, rel_tol=1e-12, abs_tol=1e-12)
        assert math.isclose(rows[k]["chained_std"], e["std"] * f, rel_tol=1e-12, abs_tol=1e-12)
        assert rows[k]["truth"] is not None
        assert f"{rows[k]['chained']:.3f}" in md
    assert rows["peg_width"]["paper_measured"] == 12.7


def test_report_without_samples_returns_2(tmp_path: Path) -> None:
    w = ArchiveWriter(tmp_path, RIG, start_ns=0)
    w.write(f"propid/{RIG}/other", b"{}", 1)
    w.close()
    assert main(Config(files=[str(tmp_path)], out=str(tmp_path / "o"))) == 2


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
    assert md1 == md2 and len(rows) == 9 and figs

"""``propid recover``: unfinished and damaged files become valid, indexed MCAP."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from propid.core.errors import ConfigError
from propid.services.archive import archive_files, is_finished, iter_messages, read_metadata
from propid.services.recorder import ArchiveWriter
from propid.services.recover import Config, default_output, main, recover_file

T0 = 1_765_600_000 * 10**9


def _unfinished(tmp_path: Path, n: int = 600, flush_every: int = 100) -> tuple[Path, list]:
    w = ArchiveWriter(tmp_path / "arch", "r", start_ns=T0, chunk_size=1 << 20)
    written = []
    for i in range(n):
        t = "propid/r/teleop/sample" if i % 2 else "propid/r/teleop/raw"
        data = json.dumps({"seq": i // 2, "stamp_ns": i}).encode()
        w.write(t, data, T0 + i * 1000)
        written.append((t, T0 + i * 1000, data))
        if (i + 1) % flush_every == 0:
            w.flush()
    # the writer is abandoned here, as a killed process leaves it: no summary, no footer
    return w.paths[0], written


def _summary(path: Path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def test_recover_makes_an_indexed_file_with_every_flushed_message(tmp_path: Path) -> None:
    path, written = _unfinished(tmp_path, n=650)  # the last 50 are in no chunk yet
    rep = recover_file(path)
    out = default_output(path)
    assert out.name.endswith(".recovered.mcap") and is_finished(out)
    assert (rep.messages, rep.chunks, rep.finished) == (600, 6, False)
    summary = _summary(out)
    assert summary.statistics.message_count == 600 and len(summary.chunk_indexes) >= 1
    with open(out, "rb") as f:
        msgs = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]
    assert msgs == written[:600]
    schemas = {s.name for s in summary.schemas.values()}
    assert schemas == {"raw_block", "sample"}
    meta = {m.name: m.data for m in read_metadata([out])}
    assert meta["propid"]["rig"] == "r"
    assert meta["propid.recover"]["messages"] == "600"
    assert archive_files([path.parent]) == [out]  # the folder now reads the recovered file


def test_recover_a_file_cut_inside_a_chunk(tmp_path: Path) -> None:
    path, written = _unfinished(tmp_path, n=600)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) - 700])  # inside the last chunk's message index/chunk
    rep = recover_file(cut, tmp_path / "fixed.mcap")
    assert rep.error.startswith("truncated record") and rep.lost_bytes > 0
    got = [(m.topic, m.log_time_ns, m.data) for m in iter_messages([tmp_path / "fixed.mcap"])]
    assert got == written[: len(got)] and 400 <= len(got) <= 600


def test_recover_a_finished_file_keeps_everything(tmp_path: Path) -> None:
    w = ArchiveWriter(tmp_path, "r", start_ns=T0)
    for i in range(10):
        w.write("propid/r/x", b'{"seq": %d}' % i, T0 + i)
    w.close()
    rep = recover_file(w.paths[0], tmp_path / "copy.mcap")
    assert rep.finished and rep.error == "" and rep.messages == 10 and rep.lost_bytes == 0
    summary = _summary(tmp_path / "copy.mcap")
    assert len(summary.channels) == 1 and len(summary.schemas) == 0  # no duplicates
    assert summary.statistics.message_count == 10


def test_main_reports_and_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path, _ = _unfinished(tmp_path, n=200)
    assert main(Config(file=str(path), out=str(tmp_path / "o.mcap"), json=True)) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["messages"] == 200 and report["output"] == str(tmp_path / "o.mcap")
    assert main(Config(file=str(path), out=str(tmp_path / "o.mcap"))) == 2  # exists
    assert "o.mcap" in capsys.readouterr().err
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x00" * 100)
    assert main(Config(file=str(junk), out=str(tmp_path / "j.mcap"))) == 2
    out = capsys.readouterr()
    assert "not an MCAP file" in out.err and out.out == ""
    assert not (tmp_path / "j.mcap").exists()  # nothing written for a file that is not MCAP
    assert main(Config(file=str(tmp_path / "missing.mcap"))) == 2
    assert "missing.mcap: no such file" in capsys.readouterr().err
    assert main(Config()) == 2
    with pytest.raises(ConfigError):
        Config(chunk_size=0)

"""Reading archives: round trips, folders of rotated files, unfinished and damaged files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from propid.services.archive import (
    ArchiveError,
    Salvage,
    archive_files,
    is_finished,
    iter_file,
    iter_messages,
    read_metadata,
)
from propid.services.recorder import ArchiveWriter

T0 = 1_765_600_000 * 10**9  # 2025-12-13, UTC epoch ns
SCHEMA = {"type": "object", "required": ["seq"]}


def _loader(name: str) -> bytes | None:
    return json.dumps({**SCHEMA, "title": name}).encode() if name != "health" else None


def _payload(i: int, topic: str) -> bytes:
    return json.dumps({"stamp_ns": i * 1000, "seq": i, "topic": topic}).encode()


def _write(out: Path, n: int, *, chunk_size: int = 2048, close: bool = True, **kw):
    """n messages round-robin on three keys, 10 ms of log time apart."""
    topics = ["propid/r/teleop/sample", "propid/r/teleop/raw", "propid/r/other/thing"]
    w = ArchiveWriter(out, "r", start_ns=T0, chunk_size=chunk_size, schema_loader=_loader, **kw)
    expected = []
    for i in range(n):
        t = topics[i % 3]
        data = _payload(i, t)
        w.write(t, data, T0 + i * 10_000_000)
        expected.append((t, T0 + i * 10_000_000, data))
    if close:
        w.close()
    return w, expected


def _tuples(msgs) -> list[tuple[str, int, bytes]]:
    return [(m.topic, m.log_time_ns, m.data) for m in msgs]


def test_round_trip_single_file(tmp_path: Path) -> None:
    w, expected = _write(tmp_path, 300)
    assert len(w.paths) == 1 and is_finished(w.paths[0])
    got = list(iter_messages([w.paths[0]]))
    assert _tuples(got) == expected
    by_topic = {m.topic: m.schema_name for m in got}
    assert by_topic == {
        "propid/r/teleop/sample": "sample",
        "propid/r/teleop/raw": "raw_block",
        "propid/r/other/thing": "",
    }
    assert all(m.publish_time_ns == m.log_time_ns for m in got)


def test_file_has_schemas_channels_and_index(tmp_path: Path) -> None:
    w, _ = _write(tmp_path, 30)
    with open(w.paths[0], "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.chunk_indexes and summary.statistics
    assert summary.statistics.message_count == 30
    channels = {c.topic: c for c in summary.channels.values()}
    assert {c.message_encoding for c in channels.values()} == {"json"}
    raw = summary.schemas[channels["propid/r/teleop/raw"].schema_id]
    assert (raw.name, raw.encoding) == ("raw_block", "jsonschema")
    assert json.loads(raw.data)["title"] == "raw_block"
    assert channels["propid/r/other/thing"].schema_id == 0
    assert all(c.compression == "zstd" for c in summary.chunk_indexes)


def test_folder_of_rotated_files_reads_in_order(tmp_path: Path) -> None:
    w, expected = _write(tmp_path / "a", 2000, max_bytes=8_000)
    assert len(w.paths) > 3
    assert archive_files([tmp_path / "a"]) == w.paths  # names sort in writing order
    assert _tuples(iter_messages([tmp_path / "a"])) == expected


def test_overlapping_files_are_merged_by_log_time(tmp_path: Path) -> None:
    a = ArchiveWriter(tmp_path, "a", start_ns=T0)
    b = ArchiveWriter(tmp_path, "b", start_ns=T0)
    for i in range(100):
        (a if i % 2 else b).write(f"propid/{'a' if i % 2 else 'b'}/x", b"{}", T0 + i)
    a.close()
    b.close()
    got = list(iter_messages([tmp_path]))
    assert [m.log_time_ns for m in got] == [T0 + i for i in range(100)]
    only_a = list(iter_messages([tmp_path], topics=["propid/a/x"]))
    assert len(only_a) == 50


def test_metadata_is_read_from_every_file(tmp_path: Path) -> None:
    w, _ = _write(tmp_path, 500, max_bytes=4_000, metadata={"config": '{"a": 1}'})
    meta = read_metadata([tmp_path])
    assert [m.path for m in meta] == w.paths
    assert [m.data["file_index"] for m in meta] == [str(i) for i in range(len(w.paths))]
    assert {m.name for m in meta} == {"propid"}
    assert all(m.data["config"] == '{"a": 1}' and m.data["rig"] == "r" for m in meta)
    assert all(m.data["software_version"] for m in meta)


def test_unfinished_file_reads_every_flushed_chunk(tmp_path: Path) -> None:
    w, expected = _write(tmp_path, 500, close=False)
    w.flush()
    w.write("propid/r/teleop/raw", b'{"seq": 9999}', T0 + 10**12)  # in an unflushed chunk
    path = w.paths[0]
    assert not is_finished(path)
    with open(path, "rb") as f, pytest.raises(Exception):  # noqa: B017 - seeking reader fails
        list(make_reader(f).iter_messages())
    assert _tuples(iter_messages([path])) == expected
    assert read_metadata([path])[0].data["rig"] == "r"
    w.close()


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(cut=st.floats(0.0, 1.0))
def test_truncated_file_reads_a_prefix(tmp_path: Path, cut: float) -> None:
    src = tmp_path / "full"
    if not src.exists():
        _write(src, 400, chunk_size=1024)
    full = next(src.glob("*.mcap")).read_bytes()
    path = tmp_path / "cut.mcap"
    path.write_bytes(full[: int(cut * len(full))])
    ref = [(m.topic, m.log_time_ns, m.data) for m in iter_file(next(src.glob("*.mcap")))]
    salvage = Salvage(path)
    got = _tuples(salvage.messages())
    assert got == ref[: len(got)]
    assert salvage.report.messages == len(got)
    assert salvage.report.kept_bytes <= len(full) * cut + 1
    if cut < 1.0:
        assert salvage.report.error


def test_flipped_byte_stops_at_the_damaged_chunk(tmp_path: Path) -> None:
    w, expected = _write(tmp_path, 400, chunk_size=1024)
    data = bytearray(w.paths[0].read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data[: len(data) * 3 // 4]))  # unfinished and damaged
    s = Salvage(bad)
    got = _tuples(s.messages())
    assert 0 < len(got) < len(expected) and got == expected[: len(got)]
    assert "byte" in s.report.error


def test_not_mcap_and_missing_paths(tmp_path: Path) -> None:
    (tmp_path / "x.mcap").write_bytes(b"hello world, not mcap at all")
    s = Salvage(tmp_path / "x.mcap")
    assert list(s.messages()) == [] and "magic" in s.report.error
    with pytest.raises(ArchiveError):
        archive_files([tmp_path / "nope"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(ArchiveError):
        archive_files([tmp_path / "empty"])
    with pytest.raises(ArchiveError):
        archive_files([])


def test_recovered_sibling_replaces_the_unfinished_file(tmp_path: Path) -> None:
    (tmp_path / "r-1-0000.mcap").write_bytes(b"x")
    (tmp_path / "r-1-0000.recovered.mcap").write_bytes(b"x")
    (tmp_path / "r-1-0001.mcap").write_bytes(b"x")
    assert [p.name for p in archive_files([tmp_path])] == [
        "r-1-0000.recovered.mcap",
        "r-1-0001.mcap",
    ]

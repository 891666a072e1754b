"""Reading MCAP archives: single files, folders of rotated files, unfinished files.

A finished file (ends in the MCAP magic, has a summary) is read with ``mcap``'s seeking
reader through its chunk index.  An unfinished one (the recorder was killed) fails that
reader with a misleading error, so it is scanned record by record from the start and every
complete, CRC-valid record is kept up to the first damaged or truncated one
(``salvage``); ``services/recover.py`` uses the same scan to rewrite it as an indexed file.
"""

from __future__ import annotations

import heapq
import io
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    DataEnd,
    Footer,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader, breakup_chunk

from propid.core.errors import PropidError

MAGIC = bytes((137, 77, 67, 65, 80, 48, 13, 10))
_RECORD_HEADER = struct.Struct("<BQ")
#: Reorder window of the salvage path (messages): the recorder writes log times
#: non-decreasing, so this only matters for foreign files.
_REORDER_WINDOW = 4096
#: ``propid recover`` writes ``<stem>.recovered.mcap``; a folder listing then skips ``<stem>.mcap``.
RECOVERED_SUFFIX = ".recovered.mcap"


class ArchiveError(PropidError):
    """An archive path is missing, empty or not MCAP."""


@dataclass(frozen=True, slots=True)
class ArchivedMessage:
    """One recorded message: its topic (full key expression), recorder log time and
    publish time (ns, UTC epoch), raw payload and schema name ("" without schema)."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    data: bytes
    schema_name: str


@dataclass(frozen=True, slots=True)
class ArchivedMetadata:
    """A metadata record of a file of the archive."""

    path: Path
    name: str
    data: dict[str, str]


@dataclass
class SalvageReport:
    """What a record-by-record scan of one file kept and what it lost."""

    path: Path
    size_bytes: int = 0
    finished: bool = False
    kept_bytes: int = 0
    chunks: int = 0
    messages: int = 0
    metadata: int = 0
    damaged_chunks: int = 0
    error: str = ""

    @property
    def lost_bytes(self) -> int:
        return self.size_bytes - self.kept_bytes

    def as_dict(self) -> dict[str, object]:
        return {
            "path": str(self.path),
            "size_bytes": self.size_bytes,
            "finished": self.finished,
            "kept_bytes": self.kept_bytes,
            "lost_bytes": self.lost_bytes,
            "chunks": self.chunks,
            "messages": self.messages,
            "metadata": self.metadata,
            "damaged_chunks": self.damaged_chunks,
            "error": self.error,
        }


@dataclass
class Salvage:
    """Record-by-record scan of one MCAP file, stopping at the first damaged record.

    Iterate ``records()`` to get Schema, Channel, Message, Metadata and Attachment records
    in file order (chunks already broken up, each chunk kept only when whole and CRC-valid);
    ``report`` is complete once the iteration ends.
    """

    path: Path
    report: SalvageReport = field(init=False)
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        self.report = SalvageReport(self.path)
        self._summary = False

    def records(self) -> Iterator[Schema | Channel | Message | Metadata | Attachment]:
        rep = self.report
        with open(self.path, "rb") as f:
            rep.size_bytes = f.seek(0, io.SEEK_END)
            f.seek(0)
            if f.read(len(MAGIC)) != MAGIC:
                rep.error = "not an MCAP file (bad magic)"
                return
            pos = rep.kept_bytes = len(MAGIC)
            while True:
                head = f.read(_RECORD_HEADER.size)
                if not head:
                    rep.error = "file ends without a footer (unfinished)"
                    return
                if len(head) < _RECORD_HEADER.size:
                    rep.error = f"truncated record header at byte {pos}"
                    return
                opcode, length = _RECORD_HEADER.unpack(head)
                end = pos + _RECORD_HEADER.size + length
                if end > rep.size_bytes:
                    rep.error = (
                        f"truncated record (opcode 0x{opcode:02x}, {length} bytes) at byte {pos}"
                    )
                    return
                body = f.read(length)
                try:
                    parsed = list(self._parse(head + body))
                except Exception as exc:  # noqa: BLE001 - any damage ends the scan
                    if opcode == 0x06:  # a chunk
                        rep.damaged_chunks += 1
                    rep.error = f"damaged record (opcode 0x{opcode:02x}) at byte {pos}: {exc}"
                    return
                pos = rep.kept_bytes = end
                for rec in parsed:
                    if isinstance(rec, Footer):
                        rep.finished = f.read(len(MAGIC)) == MAGIC
                        if rep.finished:
                            rep.kept_bytes = rep.size_bytes
                        else:
                            rep.error = "footer without closing magic"
                        return
                    yield rec

    def _parse(
        self, raw: bytes
    ) -> Iterator[Schema | Channel | Message | Metadata | Attachment | Footer]:
        reader = StreamReader(io.BytesIO(raw), skip_magic=True, emit_chunks=True)
        try:
            record = next(reader.records)
        except McapError:  # unknown opcode: skipped by the reader, then end of buffer
            return
        if isinstance(record, Chunk):
            inner = breakup_chunk(record, validate_crc=record.uncompressed_crc != 0)
            self.report.chunks += 1  # whole and CRC-valid: breakup_chunk raised otherwise
            for rec in inner:
                yield from self._accept(rec)
        else:
            yield from self._accept(record)

    def _accept(
        self, rec: object
    ) -> Iterator[Schema | Channel | Message | Metadata | Attachment | Footer]:
        if isinstance(rec, DataEnd):
            self._summary = True  # what follows repeats the data section's records
            return
        if self._summary and not isinstance(rec, Footer):
            return
        if isinstance(rec, Schema):
            if rec.id in self.schemas:
                return
            self.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            if rec.id in self.channels:
                return
            self.channels[rec.id] = rec
        elif isinstance(rec, Message):
            if rec.channel_id not in self.channels:
                return  # orphan message (foreign file): nothing to name it by
            self.report.messages += 1
        elif isinstance(rec, Metadata):
            self.report.metadata += 1
        elif not isinstance(rec, Attachment | Footer):
            return  # indexes, statistics, data end: rebuilt by a writer
        yield rec

    def messages(self) -> Iterator[ArchivedMessage]:
        """Messages in file order."""
        for rec in self.records():
            if isinstance(rec, Message):
                yield self.archived(rec)

    def archived(self, msg: Message) -> ArchivedMessage:
        ch = self.channels[msg.channel_id]
        schema = self.schemas.get(ch.schema_id)
        return ArchivedMessage(
            ch.topic, msg.log_time, msg.publish_time, msg.data, schema.name if schema else ""
        )


def archive_files(paths: Iterable[Path | str]) -> list[Path]:
    """Expand folders to their ``*.mcap`` files (sorted by name; a file with a recovered
    sibling ``<stem>.recovered.mcap`` is replaced by it); check every path exists."""
    files: list[Path] = []
    for p in (Path(p) for p in paths):
        if p.is_dir():
            found = sorted(q for q in p.glob("*.mcap") if q.is_file())
            names = {q.name for q in found}
            found = [q for q in found if q.stem + RECOVERED_SUFFIX not in names]
            if not found:
                raise ArchiveError(f"{p}: folder has no .mcap files")
            files.extend(found)
        elif p.is_file():
            files.append(p)
        else:
            raise ArchiveError(f"{p}: no such file or folder")
    if not files:
        raise ArchiveError("no archive given")
    return files


def is_finished(path: Path) -> bool:
    """True when the file ends with the MCAP magic after a footer (a finished file)."""
    with open(path, "rb") as f:
        size = f.seek(0, io.SEEK_END)
        if size < 2 * len(MAGIC) + 29:
            return False
        f.seek(-len(MAGIC), io.SEEK_END)
        return f.read(len(MAGIC)) == MAGIC


def _seeking_summary(path: Path):  # -> Summary | None, raises on a damaged summary
    with open(path, "rb") as f:
        return SeekingReader(f).get_summary()


def _iter_finished(path: Path) -> Iterator[ArchivedMessage]:
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        for schema, channel, msg in reader.iter_messages(log_time_order=True):
            yield ArchivedMessage(
                channel.topic,
                msg.log_time,
                msg.publish_time,
                msg.data,
                schema.name if schema is not None else "",
            )


def _iter_salvaged(path: Path) -> Iterator[ArchivedMessage]:
    """File-order scan re-sorted through a bounded heap (exact for the recorder's files)."""
    heap: list[tuple[int, int, ArchivedMessage]] = []
    for i, m in enumerate(Salvage(path).messages()):
        heapq.heappush(heap, (m.log_time_ns, i, m))
        if len(heap) > _REORDER_WINDOW:
            yield heapq.heappop(heap)[2]
    while heap:
        yield heapq.heappop(heap)[2]


def iter_file(path: Path | str) -> Iterator[ArchivedMessage]:
    """Messages of one file in log-time order, finished or not."""
    path = Path(path)
    if is_finished(path):
        try:
            summary = _seeking_summary(path)
        except Exception:  # noqa: BLE001 - a damaged summary: scan instead
            summary = None
        if summary is not None and summary.chunk_indexes:
            yield from _iter_finished(path)
            return
    yield from _iter_salvaged(path)


def _time_range(path: Path) -> tuple[int, float]:
    """(first, last) log time of a file; last is +inf when unknown (unfinished file)."""
    if is_finished(path):
        try:
            summary = _seeking_summary(path)
        except Exception:  # noqa: BLE001
            summary = None
        if summary is not None and summary.chunk_indexes:
            return (
                min(c.message_start_time for c in summary.chunk_indexes),
                max(c.message_end_time for c in summary.chunk_indexes),
            )
    first = next(iter(Salvage(path).messages()), None)
    return (first.log_time_ns if first else 0), float("inf")


def iter_messages(
    paths: Iterable[Path | str], topics: Iterable[str] | None = None
) -> Iterator[ArchivedMessage]:
    """Every message of the archive in log-time order (ties: file, then file order).

    ``paths`` are files or folders of rotated files; files whose time ranges overlap are
    merged, the others chained, so only overlapping files are open at once.  ``topics``
    (full key expressions) restricts the output.
    """
    wanted = None if topics is None else set(topics)
    files = archive_files(paths)
    ranges = sorted(((*_time_range(p), i, p) for i, p in enumerate(files)))
    groups: list[list[Path]] = []
    group_end = -1.0
    for start, end, _, p in ranges:
        if groups and start < group_end:  # overlaps the current group: merge
            groups[-1].append(p)
            group_end = max(group_end, end)
        else:
            groups.append([p])
            group_end = end
    for group in groups:
        its = [iter_file(p) for p in group]
        merged = its[0] if len(its) == 1 else heapq.merge(*its, key=lambda m: m.log_time_ns)
        for m in merged:
            if wanted is None or m.topic in wanted:
                yield m


def count_messages(paths: Iterable[Path | str]) -> int | None:
    """Messages in the archive from the files' summaries (cheap), None when a file has no
    readable summary (unfinished): the total for a progress bar."""
    total = 0
    for path in archive_files(paths):
        if not is_finished(path):
            return None
        try:
            summary = _seeking_summary(path)
        except Exception:  # noqa: BLE001
            return None
        if summary is None or summary.statistics is None:
            return None
        total += summary.statistics.message_count
    return total


def read_metadata(paths: Iterable[Path | str]) -> list[ArchivedMetadata]:
    """Metadata records of every file of the archive, in file order."""
    out: list[ArchivedMetadata] = []
    for path in archive_files(paths):
        records: list[Metadata] = []
        if is_finished(path):
            try:
                with open(path, "rb") as f:
                    records = list(SeekingReader(f).iter_metadata())
            except Exception:  # noqa: BLE001 - damaged summary: scan instead
                records = []
        if not records:
            records = [r for r in Salvage(path).records() if isinstance(r, Metadata)]
        out.extend(ArchivedMetadata(path, r.name, dict(r.metadata)) for r in records)
    return out

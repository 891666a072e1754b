"""Recorder: everything under ``propid/<rig>/`` into rotating, crash-tolerant MCAP files.

``ArchiveWriter`` is the transport-free part (channels with their JSON schemas, zstd chunks,
summary and index on close, rotation by size and by duration, a metadata record per file,
``seq`` gap counting).  ``Recorder`` wires it to Zenoh: the subscriber callback only
enqueues (a bounded queue; overflow is counted as drops), a writer thread drains the queue
and ends the current chunk at least every ``flush_s`` so SIGKILL loses at most that much.
"""

from __future__ import annotations

import datetime as _dt
import fnmatch
import json
import re
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from mcap.writer import CompressionType, IndexType, Writer

from propid import __version__

#: Topic (relative to ``propid/<rig>/``) glob → schema name in ``schemas/``.
TOPIC_SCHEMAS: tuple[tuple[str, str], ...] = (
    ("teleop/raw", "raw_block"),
    ("teleop/sample", "sample"),
    ("sim/truth", "truth_block"),
    ("ident/state", "segmenter_state"),
    ("ident/estimates", "estimates"),
    ("ident/events", "event"),
    ("health/*", "health"),
    ("health", "health"),
)
METADATA_NAME = "propid"
_SEQ = re.compile(rb'"seq"\s*:\s*(-?\d+)')


def relative_topic(key: str) -> str:
    """``propid/<rig>/a/b`` → ``a/b`` (other keys unchanged)."""
    parts = key.split("/", 2)
    return parts[2] if len(parts) == 3 and parts[0] == "propid" else key


def schema_name_for(topic: str) -> str:
    """Schema name for a topic (full key or relative), "" when none is known."""
    rel = relative_topic(topic)
    for pattern, name in TOPIC_SCHEMAS:
        if fnmatch.fnmatchcase(rel, pattern):
            return name
    return ""


def _load_schema_bytes(name: str) -> bytes | None:
    """The JSON Schema text of ``name`` from ``propid.schemas``, None when unavailable."""
    try:
        from propid.schemas import load_schema
    except ImportError:
        return None
    try:
        schema = load_schema(name)
    except Exception:  # noqa: BLE001 - a missing schema file: record without schema
        return None
    if isinstance(schema, bytes | str):
        return schema.encode() if isinstance(schema, str) else schema
    return json.dumps(schema, separators=(",", ":")).encode()


def utc_stamp(ns: int) -> str:
    """``20261213T120000Z`` for a UTC epoch time in ns."""
    t = _dt.datetime.fromtimestamp(ns / 1e9, tz=_dt.timezone.utc)
    return t.strftime("%Y%m%dT%H%M%SZ")


@dataclass
class SeqCounter:
    """Per-key ``seq`` bookkeeping: ``gaps`` counts missing numbers, ``resets`` a seq that
    did not increase (publisher restarted or reordered), ``missing`` payloads without seq."""

    last: dict[str, int] = field(default_factory=dict)
    gaps: dict[str, int] = field(default_factory=dict)
    resets: dict[str, int] = field(default_factory=dict)
    missing: int = 0

    def update(self, key: str, data: bytes) -> None:
        m = _SEQ.search(data)
        if m is None:
            self.missing += 1
            return
        seq = int(m.group(1))
        prev = self.last.get(key)
        self.last[key] = seq
        if prev is None:
            return
        if seq > prev + 1:
            self.gaps[key] = self.gaps.get(key, 0) + seq - prev - 1
        elif seq <= prev:
            self.resets[key] = self.resets.get(key, 0) + 1

    @property
    def total_gaps(self) -> int:
        return sum(self.gaps.values())


class ArchiveWriter:
    """MCAP files ``<out>/<rig>-<UTC stamp>-<index>.mcap`` (no transport, no clock of its own).

    ``write(topic, data, log_time_ns)`` appends a message; a new file starts when the current
    one reaches ``max_bytes`` or spans ``max_duration_ns`` of log time.  Log times are made
    non-decreasing.  ``flush()`` ends the current chunk (what a kill can lose);
    ``close()`` writes summary and index.  Every file opens with a metadata record
    ``propid`` holding ``metadata`` plus software version, rig and file index.
    """

    def __init__(
        self,
        out_dir: Path | str,
        rig: str,
        *,
        start_ns: int,
        max_bytes: int = 512 * 2**20,
        max_duration_ns: int = 3600 * 10**9,
        chunk_size: int = 2**20,
        metadata: dict[str, str] | None = None,
        schema_loader: Callable[[str], bytes | None] = _load_schema_bytes,
    ) -> None:
        if max_bytes <= 0 or max_duration_ns <= 0 or chunk_size <= 0:
            raise ValueError("max_bytes, max_duration_ns and chunk_size must be positive")
        self.out_dir = Path(out_dir)
        self.rig = rig
        self.stamp = utc_stamp(start_ns)
        self.max_bytes = max_bytes
        self.max_duration_ns = max_duration_ns
        self.chunk_size = chunk_size
        self.metadata = dict(metadata or {})
        self._schema_loader = schema_loader
        self._schema_cache: dict[str, bytes | None] = {}
        self.paths: list[Path] = []
        self.seq = SeqCounter()
        self.messages = 0
        self.payload_bytes = 0
        self.counts: dict[str, int] = {}
        self._file: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._file_start_ns = 0
        self._last_log_ns = 0

    # ---- files ---------------------------------------------------------------------------

    @property
    def current_path(self) -> Path | None:
        return self.paths[-1] if self._writer is not None else None

    def _open(self, log_time_ns: int) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        index = len(self.paths)
        path = self.out_dir / f"{self.rig}-{self.stamp}-{index:04d}.mcap"
        self._file = open(path, "xb")  # noqa: SIM115 - closed by _finish()
        self._writer = Writer(
            self._file,
            chunk_size=self.chunk_size,
            compression=CompressionType.ZSTD,
            index_types=IndexType.ALL,
        )
        self._writer.start(profile="", library=f"propid/{__version__}")
        meta = {**self.metadata, "software_version": __version__, "rig": self.rig}
        meta["file_index"] = str(index)
        self._writer.add_metadata(METADATA_NAME, {k: str(v) for k, v in meta.items()})
        self._channels.clear()
        self._schemas.clear()
        self._file_start_ns = log_time_ns
        self.paths.append(path)

    def _finish(self) -> None:
        if self._writer is None or self._file is None:
            return
        self._writer.finish()
        self._file.close()
        self._writer = self._file = None

    def _channel(self, topic: str) -> int:
        ch = self._channels.get(topic)
        if ch is not None:
            return ch
        assert self._writer is not None
        name = schema_name_for(topic)
        schema_id = 0
        if name:
            if name not in self._schema_cache:
                self._schema_cache[name] = self._schema_loader(name)
            data = self._schema_cache[name]
            if data is not None:
                schema_id = self._schemas.get(name, 0)
                if not schema_id:
                    schema_id = self._writer.register_schema(name, "jsonschema", data)
                    self._schemas[name] = schema_id
        ch = self._writer.register_channel(topic, "json", schema_id)
        self._channels[topic] = ch
        return ch

    # ---- public --------------------------------------------------------------------------

    def write(
        self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None
    ) -> None:
        """Append one message (``topic`` the full key expression, times in ns)."""
        log_time_ns = max(int(log_time_ns), self._last_log_ns)
        self._last_log_ns = log_time_ns
        if self._writer is not None and (
            log_time_ns - self._file_start_ns >= self.max_duration_ns
            or self._file_tell() >= self.max_bytes
        ):
            self._finish()
        if self._writer is None:
            self._open(log_time_ns)
        assert self._writer is not None
        self._writer.add_message(
            self._channel(topic),
            log_time=log_time_ns,
            data=data,
            publish_time=log_time_ns if publish_time_ns is None else int(publish_time_ns),
            sequence=self.counts.get(topic, 0),
        )
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self.messages += 1
        self.payload_bytes += len(data)
        self.seq.update(topic, data)

    def _file_tell(self) -> int:
        return self._file.tell() if self._file is not None else 0

    def flush(self) -> None:
        """End the current chunk and push it to the OS (survives a kill of this process)."""
        if self._writer is not None:
            self._writer.flush()

    def close(self) -> None:
        """Finish the current file: summary, chunk and metadata index, footer."""
        self._finish()

    @property
    def bytes_written(self) -> int:
        done = sum(p.stat().st_size for p in self.paths[:-1]) if self.paths else 0
        if self.paths:
            done += self._file_tell() if self._writer is not None else self.paths[-1].stat().st_size
        return done

    def stats(self) -> dict[str, object]:
        return {
            "messages": self.messages,
            "payload_bytes": self.payload_bytes,
            "files": len(self.paths),
            "current_file": str(self.current_path) if self.current_path else "",
            "seq_gaps": self.seq.total_gaps,
            "seq_gaps_by_key": dict(self.seq.gaps),
            "seq_resets": sum(self.seq.resets.values()),
            "seq_missing": self.seq.missing,
            "counts": dict(self.counts),
        }

    def __enter__(self) -> ArchiveWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def topic_filter(include: Iterable[str], exclude: Iterable[str]) -> Callable[[str], bool]:
    """Predicate on relative topics: matches some ``include`` glob and no ``exclude`` glob
    (``fnmatch``; ``*`` also spans ``/``, so ``**`` and ``*`` both mean everything)."""
    inc, exc = tuple(include), tuple(exclude)

    def keep(rel: str) -> bool:
        return any(fnmatch.fnmatchcase(rel, p) for p in inc) and not any(
            fnmatch.fnmatchcase(rel, p) for p in exc
        )

    return keep


_ = time  # the service below uses wall and monotonic clocks

"""Recorder: everything under ``propid/<rig>/`` into rotating, crash-tolerant MCAP files.

``ArchiveWriter`` is the transport-free part (channels with their JSON schemas, zstd chunks,
summary and index on close, rotation by size and by duration, a metadata record per file,
``seq`` gap counting).  ``Recorder`` wires it to Zenoh: the subscriber callback only
enqueues (a bounded queue; overflow is counted as drops), a writer thread drains the queue
and ends the current chunk at least every ``flush_s`` so SIGKILL loses at most that much.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import fnmatch
import json
import queue
import re
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

from mcap.writer import CompressionType, IndexType, Writer

from propid import __version__
from propid.core.errors import ConfigError
from propid.core.model.task import DEFAULT_TASK, default_task_text

from .config import CommonConfig, register_section

#: Topic (relative to ``propid/<rig>/``) glob → schema name in ``schemas/``.
TOPIC_SCHEMAS: tuple[tuple[str, str], ...] = (
    ("teleop/raw", "raw_block"),
    ("teleop/sample", "sample"),
    ("sim/truth", "truth_block"),
    ("ident/state", "segmenter_state"),
    ("ident/estimates", "estimates_message"),
    ("ident/events", "event"),
    ("view/scene", "foxglove.SceneUpdate"),  # Foxglove's name: its 3D panel draws it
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
    """The exact text of ``schemas/<name>.schema.json``, None when there is none."""
    from propid.schemas import schema_text

    try:
        return schema_text(name).encode("utf-8")
    except (KeyError, OSError):
        return None


def utc_stamp(ns: int) -> str:
    """``20261213T120000Z`` for a UTC epoch time in ns."""
    t = _dt.datetime.fromtimestamp(ns / 1e9, tz=_dt.UTC)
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
        self._next_index = 0

    # ---- files ---------------------------------------------------------------------------

    @property
    def current_path(self) -> Path | None:
        return self.paths[-1] if self._writer is not None else None

    def _open(self, log_time_ns: int) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        index = self._next_index
        while True:  # another recorder of this rig started in the same second: skip its names
            path = self.out_dir / f"{self.rig}-{self.stamp}-{index:04d}.mcap"
            try:
                self._file = open(path, "xb")  # noqa: SIM115 - closed by _finish()
                break
            except FileExistsError:
                index += 1
        self._next_index = index + 1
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


# ---------------------------------------------------------------------------- the service


@dataclass
class Config:
    """``[recorder]``: what to record and how to cut files.

    ``out`` is the folder of ``<rig>-<UTC stamp>-<index>.mcap`` files; ``include`` /
    ``exclude`` are globs on the topic relative to ``propid/<rig>/`` (``fnmatch``: ``*``
    spans ``/``); a file is closed and the next begun at ``max_file_mb`` MiB or
    ``max_file_s`` seconds of log time; the current chunk is ended every ``flush_s``
    (what a SIGKILL can lose) or at ``chunk_kib`` KiB uncompressed.  ``queue_size`` bounds
    the callback → writer queue (overflow is counted as drops); ``task_file`` (a path) and
    the effective config go into each file's metadata.
    """

    common: CommonConfig = field(default_factory=CommonConfig)
    out: str = "archive"
    include: list[str] = field(default_factory=lambda: ["**"])
    exclude: list[str] = field(default_factory=list)
    max_file_mb: float = 512.0
    max_file_s: float = 3600.0
    chunk_kib: int = 1024
    flush_s: float = 0.5
    queue_size: int = 100_000
    health_period_s: float = 1.0
    task_file: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.out, str) or not self.out:
            raise ConfigError("recorder.out", "a folder path", self.out)
        for key in ("include", "exclude"):
            v = getattr(self, key)
            if not isinstance(v, list | tuple) or not all(isinstance(p, str) and p for p in v):
                raise ConfigError(f"recorder.{key}", "a list of glob patterns", v)
        if not self.include:
            raise ConfigError("recorder.include", "at least one glob pattern", self.include)
        for key in ("max_file_mb", "max_file_s", "flush_s", "health_period_s"):
            v = getattr(self, key)
            if not isinstance(v, int | float) or not 0 < v < float("inf"):
                raise ConfigError(f"recorder.{key}", "a positive finite number", v)
        if self.flush_s > 1.0:
            raise ConfigError("recorder.flush_s", "at most 1.0 (s), the crash-loss bound", v)
        for key in ("chunk_kib", "queue_size"):
            v = getattr(self, key)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ConfigError(f"recorder.{key}", "a positive integer", v)
        if self.task_file and not Path(self.task_file).is_file():
            raise ConfigError("recorder.task_file", "an existing task TOML file", self.task_file)


register_section("recorder", Config)

_STOP = object()


class Recorder:
    """Subscribes ``propid/<rig>/**`` on ``session`` and archives through an ArchiveWriter.

    ``start()`` declares the subscriber and starts the writer thread; ``stop()`` undeclares
    the subscriber, drains the queue and finishes the file (what SIGTERM does).  Clocks are
    injectable: ``clock_ns`` stamps log times (UTC epoch ns), ``monotonic`` paces flushes.
    """

    def __init__(
        self,
        config: Config,
        session: object,
        *,
        clock_ns: Callable[[], int] = time.time_ns,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self.config = config
        self.session = session
        self.prefix = f"propid/{config.common.rig}/"
        self._keep = topic_filter(config.include, config.exclude)
        self._clock_ns = clock_ns
        self._monotonic = monotonic
        self._queue: queue.Queue = queue.Queue(maxsize=config.queue_size)
        self.received = 0
        self.filtered = 0
        self.drops = 0
        self.write_errors = 0
        self.last_error = ""
        self._lock = threading.Lock()  # writer state (writer thread vs health())
        self._count_lock = threading.Lock()  # callback counters
        self._flushed = threading.Condition()
        self.flushed_messages = 0  # messages written when the last chunk was ended
        self._thread: threading.Thread | None = None
        self._subscriber: object | None = None
        Path(config.out).mkdir(parents=True, exist_ok=True)  # fail early, and it exists
        self.writer = ArchiveWriter(
            config.out,
            config.common.rig,
            start_ns=clock_ns(),
            max_bytes=int(config.max_file_mb * 2**20),
            max_duration_ns=int(config.max_file_s * 1e9),
            chunk_size=config.chunk_kib * 1024,
            metadata=self._metadata(),
        )

    def _metadata(self) -> dict[str, str]:
        meta = {"config": json.dumps(_plain(self.config), sort_keys=True)}
        if self.config.task_file:
            meta["task_file"] = self.config.task_file
            meta["task_file_text"] = Path(self.config.task_file).read_text()
        else:  # the packaged default, which the segmenter uses unless told otherwise
            meta["task_file"] = ":".join(DEFAULT_TASK)
            meta["task_file_text"] = default_task_text()
        return meta

    # ---- Zenoh side: the callback only enqueues ----------------------------------------

    def on_sample(self, sample: object) -> None:
        """Zenoh subscriber callback: filter, copy the payload, enqueue; never blocks and
        never raises into Zenoh (a sample it cannot read counts as a drop)."""
        try:
            self._on_sample(sample)
        except Exception as exc:  # noqa: BLE001
            with self._count_lock:
                self.received += 1
                self.drops += 1
            self.last_error = f"callback: {type(exc).__name__}: {exc}"

    def _on_sample(self, sample: object) -> None:
        key = str(sample.key_expr)  # type: ignore[attr-defined]
        log_ns = self._clock_ns()
        rel = key[len(self.prefix) :] if key.startswith(self.prefix) else key
        if not self._keep(rel):
            with self._count_lock:
                self.received += 1
                self.filtered += 1
            return
        ts = getattr(sample, "timestamp", None)
        pub_ns = _timestamp_ns(ts) if ts is not None else None
        data = sample.payload.to_bytes()  # type: ignore[attr-defined]
        self._put(key, data, log_ns, pub_ns)

    def enqueue(self, key: str, data: bytes, log_ns: int | None = None) -> bool:
        """Transport-free entry (tests, benches): as the callback; False when dropped."""
        return self._put(key, data, self._clock_ns() if log_ns is None else log_ns, None)

    def _put(self, key: str, data: bytes, log_ns: int, pub_ns: int | None) -> bool:
        try:
            self._queue.put_nowait((key, data, log_ns, pub_ns))
            ok = True
        except queue.Full:
            ok = False
        with self._count_lock:  # never held for more than a few instructions
            self.received += 1
            self.drops += not ok
        return ok

    # ---- writer thread ------------------------------------------------------------------

    def start(self, subscribe: bool = True) -> None:
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._thread.start()
        if subscribe:
            self._subscriber = self.session.declare_subscriber(  # type: ignore[attr-defined]
                self.prefix + "**", self.on_sample
            )

    def stop(self) -> None:
        """Stop receiving, write what is queued, finish the file (idempotent)."""
        if self._subscriber is not None:
            self._subscriber.undeclare()  # type: ignore[attr-defined]
            self._subscriber = None
        if self._thread is not None:
            self._queue.put(_STOP)
            self._thread.join()
            self._thread = None
        self.writer.close()

    def _run(self) -> None:
        flush_s = self.config.flush_s
        next_flush = self._monotonic() + flush_s
        dirty = False
        while True:
            try:
                item = self._queue.get(timeout=max(0.0, next_flush - self._monotonic()))
            except queue.Empty:
                item = None
            if item is _STOP:
                self._queue.task_done()
                break
            if item is not None:
                self._write(item)
                self._queue.task_done()
                dirty = True
            now = self._monotonic()
            if now >= next_flush:
                if dirty:
                    self._flush()
                    dirty = False
                next_flush = now + flush_s

    def _write(self, item: tuple[str, bytes, int, int | None]) -> None:
        try:
            with self._lock:
                self.writer.write(item[0], item[1], item[2], item[3])
        except Exception as exc:  # noqa: BLE001 - disk full, permissions: count, go on
            self.write_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"

    def _flush(self) -> None:
        try:
            with self._lock:
                self.writer.flush()
        except Exception as exc:  # noqa: BLE001
            self.write_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            return
        with self._flushed:
            self.flushed_messages = self.writer.messages
            self._flushed.notify_all()

    def wait_flushed(self, messages: int, timeout: float) -> bool:
        """Block until at least ``messages`` messages are on disk in ended chunks (tests)."""
        with self._flushed:
            return self._flushed.wait_for(lambda: self.flushed_messages >= messages, timeout)

    def wait_idle(self) -> None:
        """Block until every message enqueued so far is written (tests, benches)."""
        if self._thread is not None:
            self._queue.join()

    def health(self) -> dict[str, object]:
        """Counts for the health message: received, written, drops, seq gaps, errors."""
        with self._lock:
            w = self.writer.stats()
            nbytes = self.writer.bytes_written
        return {
            "received": self.received,
            "filtered": self.filtered,
            "written": w["messages"],
            "flushed": self.flushed_messages,
            "drops": self.drops,
            "queued": self._queue.qsize(),
            "seq_gaps": w["seq_gaps"],
            "seq_gaps_by_key": w["seq_gaps_by_key"],
            "seq_resets": w["seq_resets"],
            "write_errors": self.write_errors,
            "last_error": self.last_error,
            "files": w["files"],
            "current_file": w["current_file"],
            "bytes_written": nbytes,
        }


def _timestamp_ns(ts: object) -> int | None:
    """A Zenoh Timestamp as UTC epoch ns (None when not convertible)."""
    try:
        return int(ts.get_time().timestamp() * 1e9)  # type: ignore[attr-defined]
    except Exception:  # noqa: BLE001
        return None


def _plain(obj: object) -> object:
    return dataclasses.asdict(obj) if dataclasses.is_dataclass(obj) else obj


def snapshot(rec: Recorder) -> object:
    """The recorder's health snapshot: counts (received, written, flushed, drops, seq gaps
    in total and per key as ``seq_gaps:<key>``, ...), queue fill, last error."""
    from .health import Snapshot

    h = rec.health()
    names = ("received", "filtered", "written", "flushed", "drops", "queued", "seq_gaps")
    names += ("seq_resets", "write_errors", "files", "bytes_written")
    counts = {k: int(h[k]) for k in names}  # type: ignore[call-overload]
    gaps: dict[str, int] = h["seq_gaps_by_key"]  # type: ignore[assignment]
    counts.update({f"seq_gaps:{k}": int(v) for k, v in gaps.items()})
    return Snapshot(
        counts=counts,
        timing={"queue_fill_ratio": counts["queued"] / rec.config.queue_size},
        last_error=str(h["last_error"]),
        status="degraded" if counts["drops"] or counts["write_errors"] else "ok",
    )


def main(config: Config, session: object, stop: threading.Event | None = None) -> int:
    """``propid record``: archive until SIGTERM/SIGINT (or ``stop``), then finish the file.

    Liveliness token ``alive/recorder``, health on ``health/recorder`` every
    ``health_period_s`` (services/health.py).  Prints one JSON line with the files written;
    returns 0, or 1 if any message was dropped or failed to be written.
    """
    from .health import Health
    from .runtime import install_stop_signals, setup_logging

    log = setup_logging(config.common.log_level, "recorder")
    stop = stop or threading.Event()
    restore = install_stop_signals(stop)
    rec = Recorder(config, session)
    health = Health(
        session,  # type: ignore[arg-type]
        config.common.rig,
        "recorder",
        lambda: snapshot(rec),  # type: ignore[arg-type, return-value]
        period_s=config.health_period_s,
    )
    rec.start()
    log.info("recording propid/%s/** into %s", config.common.rig, config.out)
    try:
        with health:
            while not stop.wait(0.5):
                pass
            rec.stop()  # before the final "stopping" health report
    finally:
        rec.stop()
        restore()
    h = rec.health()
    files = [str(p) for p in rec.writer.paths]
    log.info("finished %d file(s), %d messages, %d drops", len(files), h["written"], h["drops"])
    summary = {k: h[k] for k in ("received", "written", "drops", "seq_gaps", "write_errors")}
    print(json.dumps({"recorder": {"out": config.out, "files": files, **summary}}), flush=True)
    return 1 if h["drops"] or h["write_errors"] else 0

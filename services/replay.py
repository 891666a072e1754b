"""Replay: republish an archive with its original timing, and read it offline.

``propid replay FILE…`` (``main``) republishes every recorded message on its key (or under
another rig prefix) spaced as recorded (recorder log times) divided by ``speed``, or as fast
as subscribers take them (``speed = "max"``: reliable publishers with congestion control
BLOCK, so nothing is dropped).  ``samples_from_archive`` is the offline path of
``propid identify FILE…``: the recorded 50 Hz samples, or the raw blocks re-decimated, as
``Sample`` objects, with ``truth_from_archive`` for the true geometry when it was recorded.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from propid.core.errors import ConfigError, MessageError
from propid.core.model.properties import Geometry
from propid.core.stream.sample import Sample

from . import session as _session
from .archive import ArchivedMessage, archive_files, iter_messages
from .config import CommonConfig, register_section
from .recorder import relative_topic, topic_filter


@dataclass
class Config:
    """``[replay]``: ``files`` (MCAP files or folders), ``speed`` K (K × real time) or
    "max"; ``rig`` republishes under ``propid/<rig>/`` ("" keeps the recorded keys);
    ``include``/``exclude`` globs on the topic relative to ``propid/<rig>/``;
    ``wait_match_s`` waits (once per key) up to that long for a subscriber before the first
    message on a key; ``loop`` replays the archive that many times (1 = once)."""

    common: CommonConfig = field(default_factory=CommonConfig)
    files: list[str] = field(default_factory=list)
    speed: float | Literal["max"] = 1.0
    rig: str = ""
    include: list[str] = field(default_factory=lambda: ["**"])
    exclude: list[str] = field(default_factory=lambda: ["health/*", "alive/*"])
    wait_match_s: float = 0.5
    loop: int = 1

    def __post_init__(self) -> None:
        if self.speed != "max" and not (
            isinstance(self.speed, int | float)
            and not isinstance(self.speed, bool)
            and math.isfinite(self.speed)
            and self.speed > 0
        ):
            raise ConfigError("replay.speed", "a positive number or 'max'", self.speed)
        if self.rig and not all(c.isalnum() or c in "_-" for c in self.rig):
            raise ConfigError("replay.rig", "letters, digits, '_' or '-' (or '')", self.rig)
        for key in ("include", "exclude"):
            v = getattr(self, key)
            if not isinstance(v, list | tuple) or not all(isinstance(p, str) and p for p in v):
                raise ConfigError(f"replay.{key}", "a list of glob patterns", v)
        if not (isinstance(self.wait_match_s, int | float) and 0 <= self.wait_match_s < 60):
            raise ConfigError("replay.wait_match_s", "a number 0..60 (s)", self.wait_match_s)
        if not isinstance(self.loop, int) or self.loop < 1:
            raise ConfigError("replay.loop", "an integer >= 1", self.loop)


register_section("replay", Config)


def retarget(topic: str, rig: str) -> str:
    """``propid/<old>/x`` → ``propid/<rig>/x``; unchanged when ``rig`` is "" or the topic
    is not under ``propid/``."""
    if not rig:
        return topic
    parts = topic.split("/", 2)
    if len(parts) == 3 and parts[0] == "propid":
        return f"propid/{rig}/{parts[2]}"
    return topic


@dataclass
class ReplayStats:
    """What a replay did: messages published, skipped by the filters, archive span (s of
    log time) and the wall time it took (s)."""

    published: int = 0
    skipped: int = 0
    errors: int = 0
    span_s: float = 0.0
    wall_s: float = 0.0
    stopped: bool = False

    @property
    def speedup(self) -> float:
        """Archive span over wall time (``inf`` when instantaneous)."""
        return self.span_s / self.wall_s if self.wall_s > 0 else math.inf

    def as_dict(self) -> dict[str, Any]:
        return {
            "published": self.published,
            "skipped": self.skipped,
            "errors": self.errors,
            "span_s": self.span_s,
            "wall_s": self.wall_s,
            "speedup": self.speedup,
            "stopped": self.stopped,
        }


def replay(
    messages: Iterable[ArchivedMessage],
    publish: Callable[[str, bytes], None],
    *,
    speed: float | Literal["max"] = 1.0,
    rig: str = "",
    keep: Callable[[str], bool] | None = None,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], Any] = time.sleep,
    stop: threading.Event | None = None,
    live: ReplayStats | None = None,
) -> ReplayStats:
    """Publish ``messages`` through ``publish(key, data)``, message k at wall time
    ``t0 + (log_k − log_0) / speed`` (``clock``/``sleep`` injectable, s); with ``speed =
    "max"`` without waiting.  ``keep`` filters on the relative topic; ``stop`` ends early.
    A ``publish`` that raises is counted in ``errors`` and the replay goes on.  ``live``
    (optional) gets the same counts added as they happen (for health)."""
    stats = ReplayStats()
    live = live if live is not None else ReplayStats()
    t0 = clock()
    log0: int | None = None
    last_log = 0
    for m in messages:
        if stop is not None and stop.is_set():
            stats.stopped = True
            break
        if keep is not None and not keep(relative_topic(m.topic)):
            stats.skipped += 1
            live.skipped += 1
            continue
        if log0 is None:
            log0 = m.log_time_ns
            t0 = clock()
        last_log = m.log_time_ns
        if speed != "max":
            delay = t0 + (m.log_time_ns - log0) / 1e9 / float(speed) - clock()
            if delay > 0:
                sleep(delay)
        try:
            publish(retarget(m.topic, rig), m.data)
        except Exception:  # noqa: BLE001 - one bad publish must not end the replay
            stats.errors += 1
            live.errors += 1
            continue
        stats.published += 1
        live.published += 1
    stats.span_s = (last_log - log0) / 1e9 if log0 is not None else 0.0
    stats.wall_s = clock() - t0
    return stats


class _Publishers:
    """Zenoh publishers declared lazily per key; reliable + BLOCK (nothing dropped)."""

    def __init__(self, session: Any, wait_match_s: float, stop: threading.Event) -> None:
        self.session = session
        self.wait_match_s = wait_match_s
        self.stop = stop
        self.pubs: dict[str, Any] = {}

    def __call__(self, key: str, data: bytes) -> None:
        pub = self.pubs.get(key)
        if pub is None:
            pub = _session.declare_publisher(self.session, key, lossless=True)
            self.pubs[key] = pub
            self._wait_match(pub)
        pub.put(data)

    def _wait_match(self, pub: Any) -> None:
        deadline = time.monotonic() + self.wait_match_s
        while not pub.matching_status.matching and time.monotonic() < deadline:
            if self.stop.wait(0.005):
                return

    def close(self) -> None:
        for pub in self.pubs.values():
            pub.undeclare()
        self.pubs.clear()


def run(
    config: Config,
    session: Any,
    stop: threading.Event | None = None,
    progress: ReplayStats | None = None,
) -> ReplayStats:
    """Replay ``config.files`` on ``session`` (``loop`` times); returns the summed stats.
    ``progress`` (optional) is updated live (published/skipped/errors) for health."""
    stop = stop or threading.Event()
    files = archive_files(config.files)
    keep = topic_filter(config.include, config.exclude)
    pubs = _Publishers(session, config.wait_match_s, stop)
    total = ReplayStats()
    try:
        for _ in range(config.loop):
            s = replay(
                iter_messages(files),
                pubs,
                speed=config.speed,
                rig=config.rig,
                keep=keep,
                sleep=stop.wait,
                stop=stop,
                live=progress,
            )
            total.published += s.published
            total.skipped += s.skipped
            total.errors += s.errors
            total.span_s += s.span_s
            total.wall_s += s.wall_s
            total.stopped = s.stopped
            if s.stopped:
                break
    finally:
        pubs.close()
    return total


def check_inputs(config: Config) -> int:
    """0 when the files are MCAP with propid data; else the message on stderr and 2 (missing,
    not MCAP) or 1 (no propid data). The CLI runs it before opening a session."""
    import sys

    from .inputs import InputError, archive_inputs, require_propid_data

    try:
        require_propid_data(archive_inputs(config.files))
    except InputError as exc:
        print(f"propid replay: error: {exc}", file=sys.stderr)
        return exc.rc
    return 0


def main(config: Config, session: Any, stop: threading.Event | None = None) -> int:
    """``propid replay``: replay ``config.files``; SIGTERM/SIGINT (or ``stop``) end it
    early.  Liveliness ``alive/replay`` and health ``health/replay`` while it runs.  Prints
    one JSON line ``{"replay": {published, skipped, errors, span_s, wall_s, speedup,
    stopped}}``; returns 0, 2 when a file is missing, not MCAP or unreadable, 1 when the
    archive holds no propid data."""
    import json
    import sys

    from .archive import ArchiveError
    from .health import Health, Snapshot
    from .runtime import install_stop_signals, setup_logging

    rc = check_inputs(config)
    if rc:
        return rc
    log = setup_logging(config.common.log_level, "replay")
    stop = stop or threading.Event()
    restore = install_stop_signals(stop)
    progress = ReplayStats()

    def snap() -> Snapshot:
        return Snapshot(
            counts={
                "published": progress.published,
                "skipped": progress.skipped,
                "errors": progress.errors,
            },
        )

    try:
        with Health(session, config.common.rig, "replay", snap):
            stats = run(config, session, stop, progress=progress)
    except ArchiveError as exc:
        print(f"propid replay: error: {exc}", file=sys.stderr)
        return 2
    finally:
        restore()
    log.info("replayed %d messages (%.1f× real time)", stats.published, stats.speedup)
    print(json.dumps({"replay": stats.as_dict()}), flush=True)
    return 0


# ---------------------------------------------------------------------------- offline


def _topic_matches(topic: str, suffix: str, rig: str | None) -> bool:
    parts = topic.split("/", 2)
    if len(parts) != 3 or parts[0] != "propid" or parts[2] != suffix:
        return False
    return rig is None or parts[1] == rig


def samples_from_archive(
    paths: Iterable[Path | str],
    source: Literal["sample", "raw"] = "sample",
    *,
    rig: str | None = None,
    decimator: Any | None = None,
    errors: list[str] | None = None,
    progress: Callable[[int], Any] | None = None,
) -> Iterator[Sample]:
    """The archive's 50 Hz samples in log-time order.

    ``source="sample"`` decodes the recorded ``teleop/sample`` messages;
    ``source="raw"`` re-decimates the recorded ``teleop/raw`` blocks through ``decimator``
    (default ``propid.core.decimate.Decimator()``).  ``rig`` restricts to one rig's keys.
    Undecodable messages are skipped; their reasons are appended to ``errors`` if given.
    ``progress(n)`` is called with the number of archive messages read so far (every 1000
    and at the end; ``archive.count_messages(paths)`` is the total, when known).
    """
    from propid.core.stream import messages as codec

    if source not in ("sample", "raw"):
        raise ConfigError("identify.source", "'sample' or 'raw'", source)
    suffix = _session.SAMPLE if source == "sample" else _session.RAW
    if source == "raw" and decimator is None:
        from propid.core.stream.decimate import Decimator

        decimator = Decimator()
    n = 0
    for n, m in enumerate(iter_messages(paths), 1):
        if progress is not None and n % 1000 == 0:
            progress(n)
        if not _topic_matches(m.topic, suffix, rig):
            continue
        try:
            if source == "sample":
                yield codec.decode_sample(m.data)
            elif decimator is not None:
                yield from decimator.update(codec.decode_raw_block(m.data))
        except (MessageError, ValueError, TypeError, KeyError) as exc:
            if errors is not None:
                errors.append(f"{m.topic} at {m.log_time_ns}: {exc}")
    if progress is not None:
        progress(n)


def truth_from_archive(paths: Iterable[Path | str], *, rig: str | None = None) -> Geometry | None:
    """The true geometry of the first decodable ``sim/truth`` block, None when the archive
    has none (a real rig)."""
    from propid.core.stream import messages as codec

    for m in iter_messages(paths):
        if not _topic_matches(m.topic, _session.TRUTH, rig):
            continue
        try:
            return codec.decode_truth_block(m.data).geometry
        except (MessageError, ValueError, TypeError, KeyError):
            continue
    return None


def truths_from_archive(
    paths: Iterable[Path | str], *, rig: str | None = None
) -> list[tuple[int, Geometry]]:
    """``(stamp_ns, geometry)`` of every ``sim/truth`` block whose geometry differs from the
    block before (a new simulated trial's), in log-time order; [] for a real rig."""
    from propid.core.stream import messages as codec

    out: list[tuple[int, Geometry]] = []
    for m in iter_messages(paths):
        if not _topic_matches(m.topic, _session.TRUTH, rig):
            continue
        try:
            block = codec.decode_truth_block(m.data)
        except (MessageError, ValueError, TypeError, KeyError):
            continue
        if not out or block.geometry != out[-1][1]:
            out.append((block.stamp_ns, block.geometry))
    return out


def priors_from_archive(
    paths: Iterable[Path | str], *, rig: str | None = None
) -> list[tuple[int, dict[str, float]]]:
    """``(stamp_ns, rig_prior)`` of every archived ``ident/estimates`` message that names the
    compliance its trial started from (services/rig.py LearnedCompliance), in log order; []
    when the live segmenter learned none."""
    out: list[tuple[int, dict[str, float]]] = []
    for m in iter_messages(paths):
        if not _topic_matches(m.topic, _session.ESTIMATES, rig):
            continue
        try:
            d = json.loads(m.data)
            prior, stamp = d.get("rig_prior"), d.get("stamp_ns")
        except (ValueError, AttributeError):
            continue
        if isinstance(prior, dict) and prior and isinstance(stamp, int):
            values = {k: float(v) for k, v in prior.items() if isinstance(v, int | float)}
            out.append((stamp, values))
    return out


def truth_at(truths: list[tuple[int, Geometry]], stamp_ns: int) -> Geometry | None:
    """The geometry in effect at ``stamp_ns`` (the first one before any), None if none."""
    if not truths:
        return None
    current = truths[0][1]
    for t, g in truths:
        if t > stamp_ns:
            break
        current = g
    return current

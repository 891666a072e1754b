"""``propid recover FILE [-o OUT]``: salvage an unfinished MCAP file into a valid indexed one.

The file is scanned record by record (``archive.Salvage``) up to the first damaged or
truncated record; every complete chunk before it is rewritten with ``mcap``'s writer, which
adds the summary, chunk and message indexes and the footer that the killed recorder never
wrote.  The default output is ``<FILE stem>.recovered.mcap`` beside it; reading a folder
then uses the recovered file instead of the unfinished one (``archive.archive_files``).
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, IndexType, Writer

from propid import __version__
from propid.core.errors import ConfigError

from .archive import RECOVERED_SUFFIX, Salvage, SalvageReport
from .config import register_section


@dataclass
class Config:
    """``file``: the MCAP file to salvage; ``out``: where to write ("" = beside it as
    ``<stem>.recovered.mcap``); ``json``: print the report as one JSON object."""

    file: str = ""
    out: str = ""
    json: bool = False
    chunk_size: int = 2**20

    def __post_init__(self) -> None:
        if not isinstance(self.file, str | Path):
            raise ConfigError("recover.file", "path of an MCAP file", self.file)
        if not isinstance(self.out, str | Path):
            raise ConfigError("recover.out", "output path or ''", self.out)
        if not isinstance(self.chunk_size, int) or self.chunk_size <= 0:
            raise ConfigError("recover.chunk_size", "positive int (bytes)", self.chunk_size)


register_section("recover", Config)


def default_output(path: Path) -> Path:
    """``dir/name.mcap`` → ``dir/name.recovered.mcap``."""
    return path.with_name(path.stem + RECOVERED_SUFFIX)


def recover_file(
    src: Path | str, dst: Path | str | None = None, chunk_size: int = 2**20
) -> SalvageReport:
    """Rewrite every intact record of ``src`` into a finished, indexed ``dst``.

    Returns the scan's report (messages and chunks kept, bytes lost, the reason it stopped).
    Raises FileExistsError if ``dst`` exists and FileNotFoundError if ``src`` does not.
    """
    src = Path(src)
    dst = default_output(src) if dst is None or str(dst) == "" else Path(dst)
    if not src.is_file():
        raise FileNotFoundError(src)
    if src.resolve() == dst.resolve():
        raise FileExistsError(f"{dst}: output would overwrite the input")
    salvage = Salvage(src)
    tmp = dst.with_name(dst.name + ".part")
    with open(tmp, "wb") as f:
        writer = Writer(
            f, chunk_size=chunk_size, compression=CompressionType.ZSTD, index_types=IndexType.ALL
        )
        writer.start(profile="", library=f"propid-recover/{__version__}")
        _copy_records(salvage, writer)
        rep = salvage.report
        writer.add_metadata(
            "propid.recover",
            {
                "source": str(src),
                "software_version": __version__,
                **{k: str(v) for k, v in rep.as_dict().items() if k != "path"},
            },
        )
        writer.finish()
    if dst.exists():
        tmp.unlink()
        raise FileExistsError(dst)
    tmp.rename(dst)
    return rep


def _copy_records(salvage: Salvage, writer: Writer) -> None:
    """Write every intact record ``salvage`` yields to ``writer``, its schema and channel ids
    renumbered as the writer registers them."""
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    for rec in salvage.records():
        if isinstance(rec, Schema):
            schema_ids[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
        elif isinstance(rec, Channel):
            channel_ids[rec.id] = writer.register_channel(
                rec.topic,
                rec.message_encoding,
                schema_ids.get(rec.schema_id, 0),
                dict(rec.metadata),
            )
        elif isinstance(rec, Message):
            writer.add_message(
                channel_ids[rec.channel_id],
                log_time=rec.log_time,
                data=rec.data,
                publish_time=rec.publish_time,
                sequence=rec.sequence,
            )
        elif isinstance(rec, Metadata):
            writer.add_metadata(rec.name, dict(rec.metadata))
        elif isinstance(rec, Attachment):
            writer.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)


def main(config: Config) -> int:
    """Run ``propid recover``; print the report; 0 when something was salvaged, 2 when the
    file is missing or not MCAP (nothing is written) or the output exists."""
    from .inputs import InputError, check_mcap

    if not config.file:
        print("propid recover: error: give the MCAP FILE to salvage", file=sys.stderr)
        return 2
    src = Path(config.file)
    dst = Path(config.out) if config.out else default_output(src)
    try:
        check_mcap(src)
        rep = recover_file(src, dst, chunk_size=config.chunk_size)
    except InputError as exc:
        print(f"propid recover: error: {exc}", file=sys.stderr)
        return exc.rc
    except FileExistsError as exc:
        print(
            f"propid recover: error: {exc.args[0] if exc.args else dst} exists "
            "(remove it or give --out)",
            file=sys.stderr,
        )
        return 2
    except (FileNotFoundError, IsADirectoryError, PermissionError) as exc:
        print(f"propid recover: error: {exc.filename or src}: {exc.strerror or exc}",
              file=sys.stderr)  # fmt: skip
        return 2
    out = {"output": str(dst), **rep.as_dict()}
    if config.json:
        print(json.dumps(out))
    else:
        state = "was finished" if rep.finished else f"stopped: {rep.error}"
        print(
            f"{src} -> {dst}: kept {rep.messages} messages in {rep.chunks} chunks, "
            f"{rep.metadata} metadata; lost {rep.lost_bytes} of {rep.size_bytes} bytes "
            f"({state})"
        )
    return 1 if rep.error.startswith("not an MCAP file") else 0

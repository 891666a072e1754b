"""The input files of the offline commands, checked before any work: one message per
problem and the exit code a user expects.

* a path that does not exist, a folder without ``.mcap`` files, a file that is not MCAP:
  :class:`InputError` with ``rc`` 2;
* an MCAP file with no channel under ``propid/``: ``rc`` 1 (:func:`require_propid_data`).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from propid.core.errors import PropidError

#: The first bytes of every MCAP file (the magic, then the format version).
MCAP_MAGIC = b"\x89MCAP0\r\n"


class InputError(PropidError):
    """An input file the command cannot use; ``rc`` is the exit code to return."""

    def __init__(self, message: str, rc: int = 2) -> None:
        super().__init__(message)
        self.rc = rc


def check_mcap(path: Path) -> None:
    """InputError (rc 2) unless ``path`` is a readable file that starts like MCAP."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(MCAP_MAGIC))
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, expected an MCAP file") from None
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read: {e.strerror or e}") from None
    if head != MCAP_MAGIC:
        shown = head[:8].hex(" ") if head else "an empty file"
        raise InputError(f"{path}: not an MCAP file (expected the MCAP magic, found {shown})")


def archive_inputs(paths: Iterable[str | Path]) -> list[Path]:
    """The files of ``paths`` (folders expanded as ``archive.archive_files`` does), each
    checked with :func:`check_mcap`; InputError (rc 2) on the first bad one."""
    from .archive import ArchiveError, archive_files

    paths = list(paths)
    if not paths:
        raise InputError("give at least one MCAP file or folder")
    try:
        files = archive_files(paths)
    except ArchiveError as e:
        raise InputError(str(e)) from None
    for f in files:
        check_mcap(f)
    return files


def require_propid_data(files: list[Path], what: str = "propid data") -> None:
    """InputError (rc 1) when the MCAP files hold no message under ``propid/``."""
    from .archive import iter_file

    for f in files:
        if any(m.topic.startswith("propid/") for m in iter_file(f)):
            return
    names = ", ".join(str(f) for f in files)
    raise InputError(f"{names}: an MCAP file but it holds no {what} (no propid/… channel)", rc=1)

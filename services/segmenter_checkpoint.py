"""The segmenter's checkpoint: the current trial's TrialRecord saved to a file at most every
period and loaded at start, and the decimator's recent samples (``teleop/recent``) fetched
for the catch-up when a restarted segmenter resumes that trial."""

from __future__ import annotations

import time
from pathlib import Path

import zenoh

from propid.core.errors import MessageError
from propid.core.stream.messages import parse_json, sample_from_dict_with_seq
from propid.core.stream.sample import Sample

from .runtime import BadInput
from .session import RECENT, key, query
from .trial_record import TrialRecord


class Checkpoint:
    """The checkpoint file ``path`` ("" = off): :meth:`load` the record a previous process
    left, :meth:`save` the current one (at most every ``period_s``, and only when it grew,
    unless forced). Unreadable or unwritable files are reported through ``bad``."""

    def __init__(self, path: str, period_s: float, bad: BadInput) -> None:
        self.path = path
        self.period_s = period_s
        self.bad = bad
        self._saved_at = 0.0
        self._saved_len = -1

    def load(self) -> TrialRecord | None:
        """The saved record, None when off, absent or unreadable (then starting afresh)."""
        if not self.path or not Path(self.path).exists():
            return None
        try:
            return TrialRecord.load(self.path)
        except MessageError as e:
            self.bad.report("checkpoint", f"{e}; starting afresh")
            return None

    def save(self, record: TrialRecord, force: bool = False) -> None:
        """Write ``record`` (at most every ``period_s`` unless ``force``)."""
        if not self.path:
            return
        now = time.monotonic()
        if not force and (now - self._saved_at < self.period_s):
            return
        if len(record) == self._saved_len and not force:
            return
        try:
            record.save(self.path)
        except OSError as e:
            self.bad.report("checkpoint", f"cannot write {self.path}: {e}")
        self._saved_at, self._saved_len = now, len(record)


def fetch_recent(session: zenoh.Session, rig: str, bad: BadInput) -> list[tuple[Sample, int]]:
    """The decimator's recent samples (``teleop/recent``) with their ``seq``, decoded and
    bounded like any input, sorted by stamp; [] when nobody answers."""
    try:
        replies = query(session, key(rig, RECENT), timeout_s=3.0)
    except Exception as e:  # noqa: BLE001 - no catch-up: the gap is flagged instead
        bad.report("catch_up", f"no recent samples: {e}")
        return []
    out: list[tuple[Sample, int]] = []
    for _, payload in replies[:1]:
        try:
            items = parse_json(payload).get("samples")
            for d in items if isinstance(items, list) else []:
                out.append(sample_from_dict_with_seq(d))
        except MessageError as e:
            bad.report("catch_up", f"bad recent sample: {e}")
    return sorted(out, key=lambda x: x[0].stamp_ns)

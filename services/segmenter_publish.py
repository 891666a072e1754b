"""What the segmenter publishes: the ``ident/estimates`` wire form, the ``trial`` event, and
the three streams ``ident/state``, ``ident/estimates`` and ``ident/events`` (their
publishers, per-stream ``seq`` and counts of what went out and what failed)."""

from __future__ import annotations

from typing import Any

import zenoh

from propid.core.ident.refine import RefineResult
from propid.core.model.task import SubtaskSpec
from propid.core.stream.messages import to_json

from .runtime import BadInput
from .session import ESTIMATES, EVENTS, STATE, declare_stream_publisher
from .trial_record import TrialRecord


def estimates_message(
    estimates: dict[str, Any],
    stamp_ns: int,
    seq: int,
    trial: int,
    subtask: int,
    *,
    chained: dict[str, Any] | None = None,
    refined: RefineResult | None = None,
    samples: int = 0,
    refined_samples: int = -1,
    refining: bool = False,
    record: TrialRecord | None = None,
) -> dict[str, Any]:
    """The ``ident/estimates`` wire form (schemas/estimates_message.schema.json); ``record``
    gives ``complete`` (seen from the start, nothing missing), ``gaps``, ``missing_samples``
    and ``resumed``."""
    rec = record or TrialRecord()
    return {
        "complete": rec.complete,
        "gaps": rec.gaps,
        "missing_samples": rec.missing,
        "resumed": rec.resumed,
        "stamp_ns": stamp_ns,
        "seq": seq,
        "trial": trial,
        "subtask": subtask,
        "estimates": estimates,
        "chained": estimates if chained is None else chained,
        "refined": refined.to_dict() if refined is not None else None,
        "samples": samples,
        "refined_samples": refined_samples,
        "refining": refining,
    }


def trial_event(first: SubtaskSpec, stamp_ns: int, trial: int, reason: str = "") -> dict[str, Any]:
    """The ``{"kind": "trial", ...}`` event that opens trial ``trial`` at ``stamp_ns`` (ns of
    source time) in the task's ``first`` subtask (schemas/event.schema.json, without ``seq``
    and ``trial``, which :meth:`IdentPublishers.event` adds)."""
    return {
        "kind": "trial",
        "subtask": first.index,
        "name": first.name,
        "stamp_ns": stamp_ns,
        "detected_ns": stamp_ns,
        "attempt": 1,
        "reason": f"trial {trial} begins" + (f" ({reason})" if reason else ""),
    }


class IdentPublishers:
    """The segmenter's three output streams on ``rig``. Each :meth:`put` takes the stream's
    next ``seq`` (``seq[what]`` is the one the next message carries; taken even when the put
    fails), counts it in ``published`` or, when Zenoh refuses it, in ``errors`` (reported
    through ``bad``; the service keeps running)."""

    def __init__(self, session: zenoh.Session, rig: str, bad: BadInput) -> None:
        self.bad = bad
        self.errors = 0
        self.published = {"state": 0, "estimates": 0, "events": 0}
        self.seq = {"state": 0, "estimates": 0, "events": 0}
        self._pubs = {
            "state": declare_stream_publisher(session, rig, STATE),
            "estimates": declare_stream_publisher(session, rig, ESTIMATES),
            "events": declare_stream_publisher(session, rig, EVENTS),
        }

    def put(self, what: str, data: bytes) -> None:
        """Publish ``data`` on stream ``what`` ("state", "estimates" or "events")."""
        self.seq[what] += 1
        try:
            self._pubs[what].put(data)
            self.published[what] += 1
        except zenoh.ZError as e:
            self.errors += 1
            self.bad.report("publish", str(e))

    def event(self, d: dict[str, Any], trial: int) -> None:
        """Publish event ``d`` (an ``Event.to_dict()`` or a :func:`trial_event`) with its
        ``seq`` and ``trial`` set."""
        d["seq"] = self.seq["events"]
        d["trial"] = trial
        self.put("events", to_json(d))

    def close(self) -> None:
        for p in self._pubs.values():
            p.undeclare()

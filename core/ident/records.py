"""What the segmenter reports: per-sample states, subtask events and intervals, test records.

Every record's ``to_dict()`` is JSON-ready (SI units, NaN/inf as None) and matches its schema
in ``schemas/`` (segmenter_state, event).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from propid.core.ident.window_ls import WindowFit
from propid.core.model.regressors import ContactModel


def json_number(v: float) -> float | None:
    """JSON-safe float: NaN/inf → None."""
    return v if math.isfinite(v) else None


@dataclass(frozen=True, slots=True)
class Event:
    """A subtask's ``enter``/``exit``, or a ``retry``/``cycle``.

    ``stamp_ns`` is the boundary (located in hindsight, core/ident/boundary.py),
    ``detected_ns`` the sample at which the transition was decided.
    """

    kind: str  # "enter" | "exit" | "retry" | "cycle"
    subtask: int
    name: str
    stamp_ns: int
    detected_ns: int
    attempt: int
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "subtask": self.subtask,
            "name": self.name,
            "stamp_ns": self.stamp_ns,
            "detected_ns": self.detected_ns,
            "attempt": self.attempt,
            "reason": self.reason,
        }


@dataclass
class Interval:
    """A subtask's run [start_ns, end_ns] (end None while current), boundaries located in
    hindsight.

    ``data_end_ns``: the subtask's own accepted samples count up to here, less the guard —
    for a transition decided by the next subtask's first accepted window, that window's
    start, where this subtask's tests stopped deciding (later than ``end_ns`` when both
    subtasks' contacts held for a while); else ``end_ns``. None while current.
    """

    subtask: int
    name: str
    start_ns: int
    end_ns: int | None
    attempt: int
    data_end_ns: int | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "subtask": self.subtask,
            "name": self.name,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "attempt": self.attempt,
            "data_end_ns": self.data_end_ns,
        }


@dataclass(frozen=True, slots=True)
class TestRecord:
    """One contact test of a hypothesis at one sample (a cheap snapshot: numbers are
    derived in ``to_dict``).

    ``role`` is "current" or "next"; ``kind`` "fit", "single", "residual" or
    "consistency"; ``fit`` the window fit (None for residual tests or while filling);
    ``ss`` the residual test's window Σ r² (m²); ``q`` the substituted property values.
    """

    __test__ = False  # not a pytest test class despite its name

    role: str
    subtask: int
    contact: str
    kind: str
    fit: WindowFit | None
    ss: float
    cond: float
    accepted: bool
    model: ContactModel
    q: tuple[float, ...]

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "role": self.role,
            "subtask": self.subtask,
            "contact": self.contact,
            "kind": self.kind,
        }
        fit = self.fit
        if fit is None:
            out.update(r2=None, sigma=None, ss_res=json_number(self.ss), cond=None, theta=[])
            out["window_estimate"] = {}
        else:
            west: dict[str, float | None] = {}
            to_props = self.model.to_props
            if all(math.isfinite(t) for t in fit.theta) and to_props is not None:
                vals = to_props(fit.theta, self.q)
                west = {k: json_number(v) for k, v in zip(self.model.estimates, vals, strict=True)}
            out.update(
                r2=json_number(fit.r2),
                sigma=json_number(fit.sigma),
                ss_res=json_number(fit.ss_res),
                cond=json_number(self.cond),
                theta=[json_number(t) for t in fit.theta],
                window_estimate=west,
            )
        out["accepted"] = self.accepted
        return out


@dataclass(slots=True)
class SegmenterState:
    """The segmenter's output for one sample (``to_dict()`` is JSON-ready, SI units)."""

    stamp_ns: int
    subtask: int
    name: str
    attempt: int
    in_contact: bool
    force: float
    accepted: bool
    tests: tuple[TestRecord, ...]
    events: list[Event]
    estimates_changed: bool
    bad_counts: dict[str, int]
    bad_total: int
    last_bad_reason: str | None
    skipped: bool = False
    skip_reason: str | None = None
    seq: int = 0
    #: The fast path's provisional subtask (1-based) while one awaits confirmation.
    provisional: int | None = None
    #: Transitions refused as physically implausible so far, by reason (shared, read only).
    refusals: dict[str, int] = field(default_factory=dict)
    #: Refused transitions taken on a second opinion so far, by how (shared, read only).
    second_opinions: dict[str, int] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "stamp_ns": self.stamp_ns,
            "seq": self.seq,
            "subtask": self.subtask,
            "name": self.name,
            "attempt": self.attempt,
            "in_contact": self.in_contact,
            "force_filtered": json_number(self.force),
            "accepted": self.accepted,
            "hypotheses": [t.to_dict() for t in self.tests],
            "events": [e.to_dict() for e in self.events],
            "estimates_changed": self.estimates_changed,
            "bad_input": {
                "total": self.bad_total,
                "by_reason": dict(self.bad_counts),
                "last_reason": self.last_bad_reason,
            },
            "skipped": self.skipped,
            "skip_reason": self.skip_reason,
            "provisional_subtask": self.provisional,
            "refused_transitions": dict(self.refusals),
            "second_opinions": dict(self.second_opinions),
        }

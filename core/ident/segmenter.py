"""The stepped segmenter: paper §III-A steps 1–6 over a 50 Hz sample stream.

``Segmenter(task, config).update(sample) -> SegmenterState``. Per sample:

1. Bad input (a missing field, a non-numeric or non-finite field, a stamp not later than the
   last good one) is skipped and counted with its reason; ``update`` never raises on data.
   With the arm's stiffness configured, the pose is corrected for the arm's deflection
   (X − fx/k, Y − fy/k, θ − τ/k_θ; acceptance.py) before anything else.
2. The vertical force estimate is low-pass filtered; windows are tested only when the gate
   (filtered fy < ``force_threshold``) has been on for a whole window.
3. Only two hypotheses are tested: the current subtask's (its accepted windows feed the
   current estimate) and the next subtask's (its first accepted window is the transition,
   taken only when that window does not overlap the last accepted current window — where
   both explain the data the current one is kept — unless the next subtask merely adds
   contacts to the current one, as 2-contact insertion does to 1-contact insertion).
   Once the current subtask has ``min_accepted`` committed samples its windows are tested
   against its own estimate so far (a residual "consistency" gate, rebuilt as the count
   doubles) instead of by their own fit: a smooth motion under another constraint can fit
   the model's regression with other parameters (R² ≈ 1), but not the parameters already
   identified. The window fit is still computed and reported in the state when ``details``
   is on (the live default); decisions do not depend on ``details``.
   The next one is built once the current subtask has ``min_accepted`` committed samples,
   with the current estimates substituted (step 6), and rebuilt when that count doubles;
   it is fed only while it could trigger (otherwise rebuilt from the buffered window).
4. Accepted samples (the union of accepted windows) are committed ``commit_lag`` samples
   later (default 2 windows) to an exact recursive least squares estimator per (subtask,
   contact, attempt). Around a subtask boundary a guard band of ``boundary_guard`` samples
   (default half a window) on each side is left out of both subtasks' estimates: windows
   straddling a contact change can pass a test with a few samples of the other state. When
   the current subtask's windows stop passing, the newest ``boundary_guard`` samples of the
   last accepted window are dropped too (the change may be decided later than the commit
   lag, e.g. while the force gate is off as the peg tips into the hole).
   :meth:`Segmenter.estimates` combines the estimators with uncertainty (core/estimator.py).
5. Boundaries are located in hindsight once a transition is decided (core/boundary.py): an
   accepted transition walks back through the last ``locate_history`` samples (default 4
   windows) while the contacts the new subtask adds explain each sample (within
   ``locate_sigma`` robust std of their level at the end of the window, at least
   ``locate_floor``); a force-gated one walks back from the filtered gate's switch to where
   the raw force crossed ``locate_force`` × the threshold. Intervals and events carry the
   located boundary (events also the decision's stamp, ``detected_ns``); the new subtask's
   samples count from it plus the guard; after an accepted transition the old subtask's count
   up to the decided boundary (the next subtask's first window start) less the guard, as its
   tests held until then (``Interval.data_end_ns``). ``locate_sigma = 0`` and
   ``locate_force = 0`` turn it off (the boundary is then the decided one, the paper's).

Subtasks without contacts: the first (carry) ends when the force gate turns on (paper §IV-C)
and the next contact subtask begins there; a contact-free subtask after the last contact
subtask (release) begins when the gate has been off for ``liftoff_samples`` in a subtask
whose own estimate is ready and after which nothing is left to estimate (normally complete;
a seat lifted away from counts too, with complete not recognised). A new contact after
release starts a new cycle at the first contact subtask.

Retries: if the gate goes off for ``liftoff_samples`` in a contact subtask while it or a
later contact subtask still has properties to estimate (the operator lifted the peg out:
once the table and peg are known, the peg's lowest corner must also be
``liftoff_clearance`` above the table — the force also drops as the peg tips into the hole),
the attempt ends: events ``exit`` (reason ``lift_off``) and ``retry``, the segmenter
returns to the first subtask (carry) and the attempt number increments; it never waits in a
later subtask. In the new attempt the earlier estimates gate the windows from the start
(consistency test). Each attempt keeps its own accumulators; at each subtask exit its
attempts are pooled: the others statistically consistent with the latest *excited* attempt
(Mahalanobis test, ``consistency_prob``) are merged, inconsistent ones dropped and counted
(``Estimates.dropped_attempts``) — two attempts are never averaged blindly, and the latest
excited attempt wins a disagreement. An attempt whose accepted rows do not determine its
parameters (column-scaled cond > ``attempt_max_cond``: the paper's accidental straight
slide, which passes the consistency test) never decides an estimate, neither for the
reported estimates nor for substitution. Subtasks not reached again keep their earlier
estimates. The same
pooling applies across cycles (a new task after release), whose geometry may differ.

``details=False`` (used by ``identify`` when no states are kept) leaves the per-hypothesis
records out of the states; ``step(sample)`` makes the same decisions without building a state.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from propid.core.ident.acceptance import ExcitationWindow, ForceGate
from propid.core.ident.acceptance import thresholds as make_thresholds
from propid.core.ident.boundary import force_start, residual_check, walk_back
from propid.core.ident.config import SegmenterConfig, TestMode
from propid.core.ident.estimator import Estimates, LSAccumulator, combine, combined_values, pool
from propid.core.ident.window_ls import WindowedLS, WindowFit
from propid.core.model.properties import Contact
from propid.core.model.regressors import MODELS, ContactModel, clearance
from propid.core.model.task import SubtaskSpec, TaskDecomposition, load_task

__all__ = ["Event", "Interval", "Segmenter", "SegmenterState"]


#: Plausibility limits: positions (m) and angle (rad) beyond ±1 km / ±1000 rad, or a force
#: beyond ±1 MN, are bad input (they would overflow squares downstream).
_LIM = 1.0e3
_cos = math.cos
_sin = math.sin
_fsum = math.fsum
_FLIM = 1.0e6


def _num(v: float) -> float | None:
    """JSON-safe float: NaN/inf → None."""
    return v if math.isfinite(v) else None


@dataclass(frozen=True, slots=True)
class Event:
    """Subtask entry/exit (and ``retry``/``cycle``): ``stamp_ns`` is the estimated boundary
    (first sample of the accepted window, or the gate change), ``detected_ns`` the sample
    at which it was decided."""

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


#: One tested contact in a state: (role, subtask, contact, kind, fit, residual Σr², cond,
#: accepted, model, substituted q).
_TestRow = tuple[Any, ...]


def _test_dict(row: _TestRow) -> dict[str, Any]:
    role, idx, contact, kind, fit, ss, cond, ok, model, q = row
    out: dict[str, Any] = {"role": role, "subtask": idx, "contact": contact, "kind": kind}
    if fit is None:
        out.update(r2=None, sigma=None, ss_res=_num(ss), cond=None, theta=[])
        out["window_estimate"] = {}
    else:
        west: dict[str, float | None] = {}
        if all(math.isfinite(t) for t in fit.theta) and model.to_props is not None:
            vals = model.to_props(fit.theta, q)
            west = {k: _num(v) for k, v in zip(model.estimates, vals, strict=True)}
        out.update(
            r2=_num(fit.r2),
            sigma=_num(fit.sigma),
            ss_res=_num(fit.ss_res),
            cond=_num(cond),
            theta=[_num(t) for t in fit.theta],
            window_estimate=west,
        )
    out["accepted"] = ok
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
    tests: tuple[_TestRow, ...]
    events: list[Event]
    estimates_changed: bool
    bad_counts: dict[str, int]
    bad_total: int
    last_bad_reason: str | None
    skipped: bool = False
    skip_reason: str | None = None
    seq: int = 0

    def to_dict(self) -> dict[str, Any]:
        hyps = [_test_dict(t) for t in self.tests]
        return {
            "stamp_ns": self.stamp_ns,
            "seq": self.seq,
            "subtask": self.subtask,
            "name": self.name,
            "attempt": self.attempt,
            "in_contact": self.in_contact,
            "force_filtered": _num(self.force),
            "accepted": self.accepted,
            "hypotheses": hyps,
            "events": [e.to_dict() for e in self.events],
            "estimates_changed": self.estimates_changed,
            "bad_input": {
                "total": self.bad_total,
                "by_reason": dict(self.bad_counts),
                "last_reason": self.last_bad_reason,
            },
            "skipped": self.skipped,
            "skip_reason": self.skip_reason,
        }


@dataclass
class Interval:
    """A subtask's run: [start_ns, end_ns] (end None while current), its boundaries located
    in hindsight (core/boundary.py). ``data_end_ns``: the subtask's own accepted samples
    count up to here, less the guard — for a transition decided by the next subtask's first
    accepted window, that window's start, where this subtask's tests stopped deciding (later
    than ``end_ns`` when both subtasks' contacts held for a while); else ``end_ns``. None
    while current."""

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


class _ContactTest:
    """The window test of one contact (fit, single unknown or residual; acceptance.py)."""

    __slots__ = (
        "model",
        "contact",
        "kind",
        "q",
        "thr",
        "row",
        "res",
        "wls",
        "exc",
        "ring",
        "ss",
        "head",
        "n",
        "window",
        "fit",
        "cond",
        "ok",
        "spread",
        "moving",
        "res_max",
        "min_spread2",
        "chi2",
    )

    def __init__(
        self,
        contact: Contact,
        fitted: bool,
        known: dict[str, float],
        config: SegmenterConfig,
        spread: Any,
    ) -> None:
        m: ContactModel = MODELS[contact]
        self.model = m
        self.contact = contact.value
        self.window = config.window
        self.fit: WindowFit | None = None
        self.cond = math.nan
        self.ok = False
        self.exc: ExcitationWindow | None = None
        self.wls: WindowedLS | None = None
        self.spread = spread
        self.moving = False
        self.ss = math.nan
        self.res = None
        if fitted:
            self.kind = m.kind
            self.q = tuple(known[k] for k in m.needs)
            self.row = m.row_at(self.q)  # type: ignore[misc]  # (φ..., τ), q bound
            self.wls = WindowedLS(m.n_params, config.window)
            if m.n_params >= 2:
                self.exc = ExcitationWindow(m.n_params, config.window)
            self.thr = make_thresholds(config, m.n_params, m.has_intercept)
        else:
            self.kind = "residual"
            self.q = tuple(known[k] for k in m.residual_needs)
            self.res = m.residual_at(self.q)  # type: ignore[misc]  # r², q bound
            self.ring = [0.0] * config.window
            self.ss = 0.0
            self.head = 0
            self.n = 0
            self.thr = make_thresholds(config, 0, False)
        self.res_max = self.thr.res_ss_max
        self.min_spread2 = self.thr.min_spread2
        self.chi2 = self.thr.mode is TestMode.CHI2

    def update(self, x: float, y: float, c: float, s: float, th: float) -> bool:
        """Feed one sample; True when this contact's window passes (False while filling)."""
        res = self.res
        if res is not None:
            r2 = res(x, y, c, s, th)
            w = self.window
            ring = self.ring
            h = self.head
            n = self.n
            if n < w:
                self.n = n = n + 1
                ss = self.ss + r2
            else:
                ss = self.ss + (r2 - ring[h])
            ring[h] = r2
            h += 1
            if h == w:  # once per window: re-sum, no drift
                h = 0
                ss = _fsum(ring)
            self.head = h
            self.ss = ss
            ok = n == w and ss <= self.res_max  # accept_residual(ss, self.thr)
            if ok and self.moving:
                ok = self.spread() >= self.min_spread2
            self.ok = ok
            return ok
        row = self.row(x, y, c, s, th)
        exc = self.exc
        if exc is not None:
            exc.push(row, self.window)  # reads the row's first p entries (φ)
        fit = self.wls.update_row(row)  # type: ignore[union-attr]
        self.fit = fit
        if fit is None:
            self.cond = math.nan
            self.ok = False
            return False
        thr = self.thr
        if exc is None:  # accept_single, inlined
            self.cond = 1.0
            ok = fit.ss_res <= thr.ss_max if self.chi2 else fit.sigma <= thr.sigma_max
            ok = ok and self.spread() >= thr.min_spread2
        else:  # accept_fit, inlined
            self.cond = math.nan
            ok = fit.ss_res <= thr.ss_max if self.chi2 else fit.r2 >= thr.r2_min
            if ok:  # the excitation bound only when the fit passes (it costs a 4×4 det)
                self.cond = cond = exc.bound()
                ok = cond <= thr.max_cond
        self.ok = ok
        return ok

    def replay(self, pts: list[tuple[Any, ...]]) -> bool:
        """Feed buffered samples (x, y, cos θ, sin θ, θ, stamp), oldest first: the same state
        and answer as ``update`` on each in turn. Samples that cannot complete the window are
        only stored (no test, no fit: ``update`` would return False for them)."""
        last = pts[-1]
        head = pts[:-1]
        if head:
            res = self.res
            if res is None:
                fn, exc, w = self.row, self.exc, self.window
                rows = [fn(x, y, c, s, th) for x, y, c, s, th, _ in head]
                if exc is not None:
                    for row in rows:
                        exc.push(row, w)
                self.wls.prefill(rows)  # type: ignore[union-attr]
            elif self.n + len(head) < self.window:  # filling: no wrap, no test
                ring, h, ss = self.ring, self.head, self.ss
                for x, y, c, s, th, _ in head:
                    r2 = res(x, y, c, s, th)
                    ss = ss + r2
                    ring[h] = r2
                    h += 1
                self.n += len(head)
                self.head = h
                self.ss = ss
            else:
                for x, y, c, s, th, _ in head:
                    self.update(x, y, c, s, th)
        return self.update(last[0], last[1], last[2], last[3], last[4])

    def snapshot(self, role: str, idx: int) -> _TestRow:
        """Cheap per-sample record (a tuple); numbers are derived in ``to_dict``."""
        return (role, idx, self.contact, self.kind, self.fit, self.ss, self.cond, self.ok,
                self.model, self.q)  # fmt: skip


class _Hypothesis:
    """All contact tests of one subtask, fed the same samples.

    With ``consistency`` (the subtask's own estimates so far), each fitted contact whose
    estimate is known is tested by its residual against that estimate (a validation gate);
    its window fit is then advisory — reported when ``details`` is on, not a condition of
    acceptance, and not computed at all without details.
    """

    __slots__ = (
        "spec",
        "tests",
        "gates",
        "advisory",
        "known",
        "accepted",
        "ready_n",
        "one",
        "_gated",
        "_details",
    )

    def __init__(
        self,
        spec: SubtaskSpec,
        known: dict[str, float],
        config: SegmenterConfig,
        spread: Any,
        consistency: dict[str, float] | None = None,
        details: bool = True,
        reuse: list[_ContactTest] | None = None,
    ) -> None:
        self.spec = spec
        self.known = dict(known)
        if reuse is not None:  # the same substituted values: keep the tests and their windows
            self.tests = list(reuse)
        else:
            self.tests = [
                _ContactTest(c, c in spec.fitted, known, config, spread) for c in spec.contacts
            ]
        gated: set[str] = set()
        if consistency is not None:  # fitted contacts checked against their own estimate
            for c in spec.fitted:
                if all(k in consistency for k in MODELS[c].residual_needs):
                    t = _ContactTest(c, False, consistency, config, spread)
                    t.kind = "consistency"
                    # a single unknown is constant in a pause: the window must still move
                    t.moving = MODELS[c].kind == "single"
                    self.tests.append(t)
                    gated.add(c.value)
        self._gated = gated
        self._details = details
        self.index()
        self.accepted = False
        self.ready_n = 0

    def index(self) -> None:
        """Tests that decide acceptance, and advisory fits (fed only for the record)."""
        gated = self._gated
        self.gates = [t for t in self.tests if t.res is not None or t.contact not in gated]
        self.advisory = [t for t in self.tests if t not in self.gates] if self._details else []
        #: the only test to feed (one gate, no advisory fit): callers may feed it directly
        self.one = self.gates[0] if len(self.gates) == 1 and not self.advisory else None

    def update(self, x: float, y: float, c: float, s: float, th: float) -> bool:
        ok = True
        for t in self.gates:
            if not t.update(x, y, c, s, th):
                ok = False
        if self.advisory:
            for t in self.advisory:
                t.update(x, y, c, s, th)
        self.accepted = ok
        return ok

    def replay(self, pts: list[tuple[Any, ...]]) -> bool:
        """``update`` on each buffered sample in turn (test by test: the tests are
        independent and the spread they may read is the current window's throughout)."""
        ok = True
        for t in self.gates:
            if not t.replay(pts):
                ok = False
        for t in self.advisory:
            t.replay(pts)
        self.accepted = ok
        return ok


class Segmenter:
    """Stepped segmenter and estimator (module docstring). ``reset()``, ``update(sample)``,
    ``estimates()``, ``intervals()``.

    ``details=False`` leaves the per-hypothesis records out of the states (``tests`` empty;
    everything else is the same) — the offline fast path when no state is kept.
    """

    def __init__(
        self,
        task: TaskDecomposition | None = None,
        config: SegmenterConfig | None = None,
        details: bool = True,
    ) -> None:
        self.details = details
        self.task = task if task is not None else load_task(None)
        self.config = config if config is not None else SegmenterConfig()
        self._subs = self.task.subtasks
        self._contactful = [sp.has_contact for sp in self._subs]
        # Next subtask only adds contacts to the current one: its data also fits the current
        # hypothesis, so the transition may not wait for the current window to fail.
        self._adds = [
            i + 1 < len(self._subs)
            and set(sp.contacts) <= set(self._subs[i + 1].contacts)
            and bool(sp.contacts)
            for i, sp in enumerate(self._subs)
        ]
        self.reset()

    # -- public --------------------------------------------------------------------------

    def reset(self) -> None:
        cfg = self.config
        kx, kt = cfg.arm_stiffness_n_per_m, cfg.arm_stiffness_nm_per_rad
        self._cx = 1.0 / kx if kx is not None else 0.0
        self._ct = 1.0 / kt if kt is not None else 0.0
        self._comp = kx is not None or kt is not None
        w = cfg.window
        self._gate = ForceGate(cfg.force_cutoff_hz, cfg.sample_period_s, cfg.force_threshold)
        # ring of the window's samples: (x, y, cos θ, sin θ, θ, stamp_ns)
        ring0 = (0.0, 0.0, 1.0, 0.0, 0.0, 0)
        self._ring: list[tuple[float, float, float, float, float, int]] = [ring0] * w
        self._w = w
        # boundary location in hindsight (core/boundary.py) looks back ``_nl`` samples
        self._nl = cfg.locate_history if cfg.locate_history is not None else 4 * w
        self._start_k = 0  # index of the current subtask's first sample
        self._k = -1  # index of the latest good sample
        self._sums = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._ref = (0.0, 0.0, 0.0)
        self._sums_k = -1  # the sample the sums are up to date with
        # the last ``_nh`` good samples (ring tuples) and their raw vertical force: two
        # windows for the spread's sums, ``_nl`` for boundary location
        self._nh = max(2 * w, self._nl)
        self._hist: list[tuple[float, float, float, float, float, int]] = [ring0] * self._nh
        self._hist_fy: list[float] = [0.0] * self._nh
        self._cur = 0
        self._attempt = 1
        self._hcur: _Hypothesis | None = None
        self._hnext: _Hypothesis | None = None
        self._next_stale = False
        self._retrying = False
        self._known_key: tuple[int, int] | None = None
        self._known_val: dict[str, float] = {}
        self._memo: dict = {}
        self._acc: dict[tuple[int, Contact], list[LSAccumulator]] = {}
        self._cur_acc: list[tuple[ContactModel, LSAccumulator]] = []
        self._last_added = -1
        self._last_acc_k = -1
        self._prev_n = 0
        self._pending: deque[tuple[int, tuple[float, float, float, float, float, int]]] = deque()
        self._rows_of: list[tuple[ContactModel, LSAccumulator]] | None = None
        self._rows: list[tuple[Any, Any]] = []  # (commit row of q0, accumulator's add_row)
        self._min_acc = cfg.min_accepted
        self._needs: dict[int, tuple[str, ...]] = {}
        self._lev2 = cfg.spread_lever * cfg.spread_lever
        self._liftoff = cfg.liftoff_samples
        self._lag = cfg.commit_lag if cfg.commit_lag is not None else 2 * w
        self._guard = cfg.boundary_guard if cfg.boundary_guard is not None else w // 2
        self._next_fail_n = 0
        self._entry_k = 0
        self._gated = 0
        self._off = 0
        self._bad: dict[str, int] = {}
        self._bad_total = 0
        self._dropped = 0
        self._last_bad: str | None = None
        self._last_stamp: int | None = None
        self._est: Estimates | None = None
        self._intervals: list[Interval] = []
        self._seq = 0
        self._events: list[Event] = []

    def estimates(self) -> Estimates:
        """The combined property estimates (SI) with std, over all accepted samples."""
        if self._est is None:
            cfg = self.config
            self._est = combine(self.task, self._acc, cfg.consistency_prob, cfg.attempt_max_cond)
            self._est.dropped_attempts += self._dropped
        return self._est

    def intervals(self) -> list[Interval]:
        """Subtask runs so far (the current one with end_ns None)."""
        return list(self._intervals)

    @property
    def subtask(self) -> int:
        """Current subtask, 1-based."""
        return self._cur + 1

    def update(self, sample: Any) -> SegmenterState:
        """Process one 50 Hz sample: a core/sample.py Sample, any object with its fields, or
        a mapping with its field names (stamp_ns, x, y, theta, fy required; others 0)."""
        out = self._process(sample)
        if out.__class__ is str:
            return self._skipped(out)  # type: ignore[arg-type]
        return self._state(self._last_stamp, out)  # type: ignore[arg-type]

    def step(self, sample: Any) -> list[Event]:
        """``update`` without building the state: the same decisions, returns this sample's
        events (the offline fast path; :attr:`bad_counts` has the bad-input counts)."""
        self._process(sample)
        return self._events

    @property
    def bad_counts(self) -> dict[str, int]:
        """Bad-input counts by reason since reset."""
        return dict(self._bad)

    def _process(self, sample: Any) -> bool | str:
        """One sample: True/False (estimates changed) or the reason it was skipped."""
        if self._events:
            self._events = []
        try:
            stamp = sample.stamp_ns
            x = sample.x
            y = sample.y
            th = sample.theta
            fy = sample.fy
            vx, vy, om, fx, tq = sample.vx, sample.vy, sample.omega, sample.fx, sample.torque
        except AttributeError as exc:
            if not isinstance(sample, Mapping):
                return self._bad_input(f"missing field: {getattr(exc, 'name', exc)}")
            try:  # a decoded message (dict with the Sample's field names)
                stamp = sample["stamp_ns"]
                x, y, th, fy = sample["x"], sample["y"], sample["theta"], sample["fy"]
                vx, vy = sample.get("vx", 0.0), sample.get("vy", 0.0)
                om, fx, tq = (
                    sample.get("omega", 0.0),
                    sample.get("fx", 0.0),
                    sample.get("torque", 0.0),
                )
            except KeyError as key:
                return self._bad_input(f"missing field: {key.args[0]}")
        if type(stamp) is not int:
            return self._bad_input("stamp_ns not an integer")
        try:
            tot = x + y + th + fy + vx + vy + om + fx + tq  # NaN/inf if any field is
            finite = tot - tot == 0.0 or all(
                math.isfinite(v) for v in (x, y, th, fy, vx, vy, om, fx, tq)
            )
        except TypeError:
            return self._bad_input("non-numeric field")
        if not finite:
            return self._bad_input("non-finite field")
        if not (
            -_LIM < x < _LIM and -_LIM < y < _LIM and -_LIM < th < _LIM and -_FLIM < fy < _FLIM
        ):
            return self._bad_input("out-of-range field")
        last = self._last_stamp
        if last is not None and stamp <= last:
            return self._bad_input("repeated stamp" if stamp == last else "earlier stamp")
        self._last_stamp = stamp
        if not self._intervals:
            sp0 = self._subs[0]
            self._intervals.append(Interval(sp0.index, sp0.name, stamp, None, self._attempt))
        x = float(x)
        y = float(y)
        th = float(th)
        if self._comp:  # arm-compliance compensation: the tip, not the motor-side encoders
            x -= self._cx * fx
            y -= self._cx * fy
            th -= self._ct * tq
        c = _cos(th)
        s = _sin(th)
        w = self._w
        k = self._k = self._k + 1
        h = k % w
        ring = self._ring
        # The spread's running sums are brought up to date only when a test asks for the
        # spread (_spread2): samples are kept for two windows for that (and for _located).
        ring[h] = smp = (x, y, c, s, th, stamp)
        fy = float(fy)
        kh = k % self._nh
        self._hist[kh] = smp
        self._hist_fy[kh] = fy
        gate = self._gate  # ForceGate.update, inlined
        if gate.primed:
            gate.value += gate.alpha * (fy - gate.value)
        else:
            gate.value = fy
            gate.primed = True
        if gate.value < gate.threshold:
            self._gated += 1
            self._off = 0
        else:
            self._gated = 0
            self._off += 1
        changed = False
        if not self._contactful[self._cur]:
            if self._gated:
                self._leave_free(stamp)
                changed = True
        elif self._off >= self._liftoff and self._lift_off(stamp, x, y, c, s):
            changed = True
        else:
            changed = self._contact_step(x, y, c, s, th, stamp)
        if changed:
            self._est = None
        return changed

    # -- per-sample helpers ----------------------------------------------------------------

    def _bad_input(self, reason: str) -> str:
        self._bad[reason] = self._bad.get(reason, 0) + 1
        self._bad_total += 1
        self._last_bad = reason
        return reason

    def _skipped(self, reason: str) -> SegmenterState:
        st = self._state(self._last_stamp if self._last_stamp is not None else 0, False)
        st.skipped = True
        st.skip_reason = reason
        return st

    def _state(self, stamp: int, changed: bool) -> SegmenterState:
        spec = self._subs[self._cur]
        tests: list[_TestRow] = []
        hc = self._hcur
        if self.details:
            if hc is not None:
                tests.extend(t.snapshot("current", hc.spec.index) for t in hc.tests)
            hn = self._hnext
            if hn is not None and not self._next_stale:
                tests.extend(t.snapshot("next", hn.spec.index) for t in hn.tests)
        self._seq += 1
        return SegmenterState(
            stamp,
            spec.index,
            spec.name,
            self._attempt,
            self._gated > 0,
            self._gate.value,
            hc.accepted if hc is not None else False,
            tuple(tests),
            self._events if self._events else [],  # each state its own list
            changed,
            self._bad,
            self._bad_total,
            self._last_bad,
            seq=self._seq,
        )

    def _spread2(self) -> float:
        """Window spread² of the tip, var X + var Y + (lever·)² var θ (m²), from running
        sums shifted by a reference refreshed every window."""
        if self._sums_k != self._k:
            self._sync_sums()
        n = self._k + 1
        if n > self._w:
            n = self._w
        sx, sy, st, sxx, syy, stt = self._sums
        v = (sxx - sx * sx / n + syy - sy * sy / n + self._lev2 * (stt - st * st / n)) / n
        return v if v > 0.0 else 0.0

    def _sync_sums(self) -> None:
        """Bring the running shifted sums of the window's x, y, θ and their squares up to the
        latest sample: the reference is the sample at each multiple of the window (sums then
        re-computed from the window, no drift), then each sample adds its deviations and drops
        the one a window older — the very sums, in the same order, a per-sample update makes."""
        w = self._w
        w2 = self._nh
        hist = self._hist
        k = self._k
        j = self._sums_k
        k0 = k - k % w  # the latest reference sample
        if j < k0:
            r0 = hist[k0 % w2]
            x0, y0, t0 = r0[0], r0[1], r0[4]
            self._ref = (x0, y0, t0)
            sx = sy = st = sxx = syy = stt = 0.0
            if k0:
                for i in range(k0 - w + 1, k0):
                    r = hist[i % w2]
                    dx, dy, dt = r[0] - x0, r[1] - y0, r[4] - t0
                    sx += dx
                    sy += dy
                    st += dt
                    sxx += dx * dx
                    syy += dy * dy
                    stt += dt * dt
            j = k0
        else:
            x0, y0, t0 = self._ref
            sx, sy, st, sxx, syy, stt = self._sums
        for i in range(j + 1, k + 1):
            r = hist[i % w2]
            dx, dy, dt = r[0] - x0, r[1] - y0, r[4] - t0
            if i >= w:
                r = hist[(i - w) % w2]
                ox, oy, ot = r[0] - x0, r[1] - y0, r[4] - t0
                sx, sy, st = sx + (dx - ox), sy + (dy - oy), st + (dt - ot)
                sxx = sxx + (dx * dx - ox * ox)
                syy = syy + (dy * dy - oy * oy)
                stt = stt + (dt * dt - ot * ot)
            else:
                sx, sy, st = sx + dx, sy + dy, st + dt
                sxx, syy, stt = sxx + dx * dx, syy + dy * dy, stt + dt * dt
        self._sums = (sx, sy, st, sxx, syy, stt)
        self._sums_k = k

    def _contact_step(self, x: float, y: float, c: float, s: float, th: float, stamp: int) -> bool:
        w = self._w
        k = self._k
        hc = self._hcur
        changed = False
        if hc is not None:
            one = hc.one
            ok = (
                one.update(x, y, c, s, th) if one is not None else hc.update(x, y, c, s, th)
            ) and (self._gated >= w)
            hc.accepted = ok
            if ok:
                if self._last_added == k - 1 and self._entry_k <= k:  # _mark's usual case
                    self._pending.append((k, self._ring[k % w]))
                    self._last_added = k
                else:
                    self._mark(k - w + 1)
                self._last_acc_k = k
            elif self._last_acc_k == k - 1 and self._pending:
                self._trim_run_end()
            pend = self._pending
            if pend and pend[0][0] <= k - self._lag:
                self._commit(k - self._lag)
                changed = True
                cur = self._cur_acc
                if cur:
                    n = cur[0][1].n  # _n_committed()
                    if n >= self._min_acc and n >= 2 * hc.ready_n:
                        self._rebuild_current()
        # The next hypothesis matters only when its window cannot overlap the last accepted
        # current window (or when the next subtask only adds contacts): otherwise it is not
        # fed, and rebuilt from the buffered window when it matters again.
        cur = self._cur_acc
        n = 0
        if cur:
            n = cur[0][1].n
            tot = self._prev_n + n  # _ready()
            if not (tot >= self._min_acc and tot >= 2 * self._next_fail_n):
                return changed
        if self._adds[self._cur] or k - w + 1 > self._last_acc_k:
            hn = self._hnext
            if (
                hn is None
                or self._next_stale
                or (cur and n >= 2 * max(hn.ready_n, 1))  # _needs_refresh()
            ):
                self._build_next(reuse=hn is not None and not self._needs_refresh())
                self._next_stale = False
                hn = self._hnext
                ok = hn is not None and hn.accepted
            else:
                one = hn.one
                if one is not None:
                    hn.accepted = ok = one.update(x, y, c, s, th)
                else:
                    ok = hn.update(x, y, c, s, th)
                ok = ok and self._gated >= w
            if ok and hn is not None:
                start = max(self._k - w + 1, self._entry_k + 1)
                self._enter(hn.spec.index - 1, start, stamp, "accepted")
                return True
        else:
            self._next_stale = True
        return changed

    def _n_committed(self) -> int:
        """Samples committed to the current subtask's accumulators (all get the same rows)."""
        return self._cur_acc[0][1].n if self._cur_acc else 0

    def _ready(self) -> bool:
        """The current subtask has enough committed samples (this attempt and earlier ones
        together) to substitute its estimates."""
        if not self._cur_acc:
            return True
        n = self._prev_n + self._cur_acc[0][1].n
        return n >= self.config.min_accepted and n >= 2 * self._next_fail_n

    def _needs_refresh(self) -> bool:
        hn = self._hnext
        n = self._n_committed()
        return hn is not None and bool(self._cur_acc) and n >= 2 * max(hn.ready_n, 1)

    def _needs_known(self, spec: SubtaskSpec, known: dict[str, float]) -> bool:
        needs = self._needs.get(spec.index)
        if needs is None:  # the properties the subtask's hypothesis substitutes
            union: set[str] = set()
            for cc in spec.contacts:
                m = MODELS[cc]
                union |= set(m.needs if cc in spec.fitted else m.residual_needs)
            needs = self._needs[spec.index] = tuple(sorted(union))
        return all(k in known for k in needs)

    def _build_next(self, reuse: bool = False) -> None:
        """(Re)build the next hypothesis from the buffered window; ``reuse`` keeps the
        substituted values of the stale one (refreshed only as the committed count doubles)."""
        nxt = self._cur + 1
        if nxt >= len(self._subs) or not self._contactful[nxt]:
            self._hnext = None
            return
        spec = self._subs[nxt]
        old = self._hnext
        known = old.known if reuse and old is not None else self._known()
        if not self._needs_known(spec, known):
            self._hnext = None
            self._next_fail_n = max(1, min((a.n for _, a in self._cur_acc), default=10**9))
            return
        hyp = _Hypothesis(spec, known, self.config, self._spread2)
        hyp.ready_n = old.ready_n if reuse and old is not None else self._n_committed()
        fresh = hyp.tests
        if old is not None and not self._next_stale and old.spec is spec:
            # refreshed values: tests whose substituted values did not change keep their window
            for i, (nt, ot) in enumerate(zip(hyp.tests, old.tests, strict=True)):
                if nt.kind == ot.kind and nt.q == ot.q:
                    hyp.tests[i] = ot
            hyp.index()
            fresh = [t for t in hyp.tests if t not in old.tests]
        w = self.config.window
        pts = self._window()
        for t in fresh:
            t.replay(pts)
        hyp.accepted = all(t.ok for t in hyp.gates) and self._gated >= w
        self._hnext = hyp

    def _rebuild_current(self) -> None:
        """Current hypothesis with a consistency test against its own committed estimate:
        the window must also fit the estimate so far (RMS residual test), so windows that
        fit the contact's model only by a different set of parameters (another constraint's
        smooth motion) are not accepted. Rebuilt whenever the committed count doubles."""
        hc = self._hcur
        assert hc is not None
        known = self._known()
        keep = [t for t in hc.tests if t.kind != "consistency"]
        hyp = _Hypothesis(
            hc.spec,
            hc.known,
            self.config,
            self._spread2,
            consistency=known,
            details=self.details,
            reuse=keep,
        )
        hyp.ready_n = self._n_committed()
        # Only the new consistency tests need the buffered window (the kept tests' rows do
        # not depend on this subtask's own estimate).
        new = [t for t in hyp.tests if t.kind == "consistency"]
        w = self.config.window
        pts = self._window()
        for t in new:
            t.replay(pts)
        hyp.accepted = all(t.ok for t in hyp.gates) and self._gated >= w
        self._hcur = hyp

    def _known(self) -> dict[str, float]:
        """Property values for substitution (fast, no uncertainty; cached until a commit or a
        pooling changes them) of the subtasks up to the next one — all that the current and
        next hypotheses use (the subtasks after it may hold earlier attempts' or cycles'
        accumulators)."""
        key = (self._cur, self._attempt)  # _commit and _compact invalidate it
        if self._known_key != key:
            self._known_val = combined_values(
                self.task,
                self._acc,
                self._memo,
                self.config.attempt_max_cond,
                upto=self._subs[self._cur].index + 1,
            )
            self._known_key = key
        return self._known_val

    def _compact(self) -> None:
        """At a subtask exit: pool its attempts' accumulators into one (consistent attempts
        merged, inconsistent earlier ones dropped and counted), so history stays O(1)."""
        spec = self._subs[self._cur]
        if not self._cur_acc:
            return
        known: dict[str, float] | None = None
        for cc in spec.fitted:
            key = (spec.index, cc)
            accs = self._acc.get(key, [])
            if len(accs) < 2:
                continue
            if known is None:
                known = self._known()
            m = MODELS[cc]
            if any(k not in known for k in m.needs):
                continue
            q = tuple(known[k] for k in m.needs)
            cfg = self.config
            pooled, _used, dropped = pool(accs, q, cfg.consistency_prob, cfg.attempt_max_cond)
            self._dropped += dropped
            if pooled is not None:
                self._acc[key] = [pooled]
                self._known_key = None

    def _window(self) -> list[tuple[float, float, float, float, float, int]]:
        """The buffered window's samples, oldest first (fewer at the stream's start)."""
        w = self._w
        k = self._k
        if k >= w - 1:
            h = (k + 1) % w  # the oldest slot
            return self._ring[h:] + self._ring[:h]
        return self._ring[: k + 1]

    def _replay(self, hyp: _Hypothesis) -> None:
        """Feed the buffered window (oldest first) to a fresh hypothesis."""
        pts = self._window()
        ok = hyp.replay(pts) if pts else False
        hyp.accepted = ok and self._gated >= self.config.window

    def _mark(self, first: int) -> None:
        """Queue the accepted window's new samples; they are committed ``commit_lag`` samples
        later, unless a transition or lift-off claims them first."""
        w = self._w
        k = self._k
        lo = self._last_added + 1
        if first > lo:
            lo = first
        if self._entry_k > lo:
            lo = self._entry_k
        if lo == k:  # the usual case: one new sample
            self._pending.append((k, self._ring[k % w]))
        else:
            pend = self._pending
            ring = self._ring
            for j in range(lo, k + 1):
                pend.append((j, ring[j % w]))
        self._last_added = k

    def _trim_run_end(self) -> None:
        """The current subtask's windows just stopped passing: the newest ``boundary_guard``
        samples of the last accepted window are dropped from the queue (never committed). A
        window straddling the change can pass with a few samples of the other state (the
        residual tests bound the window's sum, not each sample), and the transition itself may
        be detected too late for the guard band at the boundary (e.g. the force drops as the
        peg tips into the hole and the gate holds the next hypothesis for a window)."""
        lo = self._last_acc_k - self._guard + 1
        pend = self._pending
        while pend and pend[-1][0] >= lo:
            pend.pop()

    def _commit(self, upto: int) -> None:
        """Add queued samples with index ≤ ``upto`` to the current accumulators."""
        pend = self._pending
        cur = self._cur_acc
        if self._rows_of is not cur or len(self._rows) != len(cur):  # at entry: q0 bound
            self._rows_of = cur
            self._rows = [(m.commit_at(acc.q0), acc.add_row) for m, acc in cur]  # type: ignore[misc]
        rows = self._rows
        while pend and pend[0][0] <= upto:
            smp = pend.popleft()[1]
            x, y, c, s, th = smp[0], smp[1], smp[2], smp[3], smp[4]
            for row, add in rows:
                add(row(x, y, c, s, th))  # [φ | τ, ∂τ/∂q] at the entry's q0
        self._est = None
        self._known_key = None

    def _flush(self, boundary_k: int) -> None:
        """At a subtask exit: commit queued samples before ``boundary_k``, drop the rest."""
        self._commit(boundary_k - 1)
        self._pending.clear()

    # -- transitions ---------------------------------------------------------------------

    def _emit(self, kind: str, idx: int, stamp: int, detected: int, reason: str = "") -> None:
        ev = Event(kind, idx + 1, self._subs[idx].name, stamp, detected, self._attempt, reason)
        if self._events:
            self._events.append(ev)
        else:  # the empty list may be shared with earlier states: never mutate it
            self._events = [ev]

    def _located(self, start_k: int, reason: str, on: bool = True) -> int:
        """Where the boundary found at ``start_k`` lies (core/boundary.py): for an
        ``accepted`` transition, the earliest held sample from which the new subtask's tests
        explain every sample; for a force-gated one, where the raw force crossed. Never
        before the current subtask's first sample, nor before the held history."""
        cfg = self.config
        base = self._held_base()
        nh = self._nh
        oldest = max(self._start_k + 1, base, 0)
        start_k = max(start_k, base, 0)
        if reason == "accepted":
            hn = self._hnext
            if cfg.locate_sigma <= 0.0 or hn is None:
                return start_k
            # only the contacts the new subtask adds mark where it begins (one that goes on
            # from the current subtask says nothing about the boundary, and its residual
            # level may drift through both)
            old = {c.value for c in self._subs[self._cur].contacts}
            tests = [t for t in hn.gates if t.contact not in old] or hn.gates
            hist = self._hist
            held = [hist[j % nh] for j in range(base, self._k + 1)]  # oldest first
            ok = residual_check(tests, held, cfg.locate_sigma, cfg.locate_floor, self._w // 2)
            if ok is None:
                return start_k
            oldest = max(oldest, self._entry_k + 1)
            return base + walk_back(ok, self._k - base, oldest - base)
        if cfg.locate_force <= 0.0 or start_k <= oldest:
            return start_k
        fy = [self._hist_fy[j % nh] for j in range(base, self._k + 1)]
        j = force_start(
            fy, start_k - base, oldest - base, cfg.force_threshold, cfg.locate_force, on
        )
        return base + j

    def _held_base(self) -> int:
        """Index of the oldest sample boundary location may use (``locate_history`` back)."""
        return max(self._k - self._nl + 1, 0)

    def _stamp_of(self, k: int) -> int:
        """Stamp of held sample ``k`` (within the last ``_nh``)."""
        return self._hist[k % self._nh][5]

    def _enter(self, new: int, start_k: int, detected: int, reason: str) -> None:
        """Leave the current subtask at sample ``start_k`` (an ``accepted`` transition:
        located first, :meth:`_located`) and enter ``new`` there."""
        base = self._held_base()
        # The old subtask's own samples count up to ``data_k`` (less the guard): for an
        # accepted transition the decided boundary (the new subtask's first window start), as
        # its tests held until then (even when the boundary is located inside that window: a
        # subtask adding a contact to the current one); for a force-gated one the located
        # boundary itself.
        data_k = -1
        if reason == "accepted":
            data_k = max(start_k, self._k - self._w + 1, 0)
            start_k = self._located(start_k, reason)
        start_k = max(start_k, base, 0)
        if data_k < 0:  # force-gated: the located boundary
            data_k = start_k
        boundary = self._stamp_of(start_k)
        self._start_k = start_k
        self._flush(data_k - self._guard)
        self._compact()
        self._emit("exit", self._cur, boundary, detected, reason)
        if self._intervals:
            self._intervals[-1].end_ns = boundary
            self._intervals[-1].data_end_ns = self._stamp_of(data_k)
        self._cur = new
        spec = self._subs[new]
        self._emit("enter", new, boundary, detected, reason)
        self._intervals.append(Interval(spec.index, spec.name, boundary, None, self._attempt))
        self._hnext = None
        self._next_stale = False
        self._next_fail_n = 0
        self._cur_acc = []
        self._last_acc_k = -1
        self._entry_k = start_k + (self._guard if reason == "accepted" else 0)
        self._last_added = self._entry_k - 1
        if not spec.has_contact:
            self._hcur = None
            return
        known = self._known()
        # On a retry within one task the earlier attempt's estimates already constrain the
        # windows (consistency test from the start); a new cycle may be a new geometry.
        hyp = _Hypothesis(
            spec,
            known,
            self.config,
            self._spread2,
            consistency=known if self._retrying else None,
            details=self.details,
        )
        for cc in spec.fitted:
            m = MODELS[cc]
            acc = LSAccumulator(m.n_params, tuple(known[q] for q in m.needs))
            self._acc.setdefault((spec.index, cc), []).append(acc)
            self._cur_acc.append((m, acc))
        self._prev_n = min(
            (sum(a.n for a in self._acc[(spec.index, cc)][:-1]) for cc in spec.fitted), default=0
        )
        self._replay(hyp)
        self._hcur = hyp
        if hyp.accepted:
            self._mark(self._k - self._w + 1)
        self._est = None

    def _leave_free(self, stamp: int) -> None:
        """Contact began in a contact-free subtask: the next contact subtask starts."""
        nxt = self._cur + 1
        while nxt < len(self._subs) and not self._subs[nxt].has_contact:
            nxt += 1
        start = self._located(self._k, "force_gate", on=True)
        if nxt >= len(self._subs):  # after release: a new cycle
            self._attempt += 1
            nxt = next(i for i, sp in enumerate(self._subs) if sp.has_contact)
            self._emit("cycle", self._cur, stamp, stamp, "contact after release")
            self._retrying = False
        self._enter(nxt, start, stamp, "force_gate")

    def _lift_off(self, stamp: int, x: float, y: float, c: float, s: float) -> bool:
        """The gate has been off for ``liftoff_samples`` in a contact subtask: a release if
        no contact subtask before the next contact-free one has anything left to estimate
        (e.g. lifted away from seat: complete was not recognised, but the task is done),
        otherwise a retry — but only once the peg is clear of the table: with the table and
        peg known, its lowest corner at least ``liftoff_clearance`` above the table line (the
        force can drop for a while as the peg tips into the hole, below the table). False:
        not a lift-off (yet)."""
        start = self._k - self._off + 1
        nxt = self._cur + 1
        while nxt < len(self._subs) and self._contactful[nxt] and not self._subs[nxt].estimates:
            nxt += 1
        if nxt < len(self._subs) and not self._contactful[nxt] and self._ready():
            self._enter(nxt, self._located(start, "force_gate", on=False), stamp, "force_gate")
            return True
        h = clearance(x, y, c, s, self._known())
        if h is not None and h < self.config.liftoff_clearance:
            return False
        start = self._located(start, "lift_off", on=False)
        self._emit("retry", self._cur, self._stamp_of(start), stamp, "lift_off")
        self._enter(0, start, stamp, "lift_off")
        self._attempt += 1
        self._retrying = True
        self._intervals[-1].attempt = self._attempt
        return True

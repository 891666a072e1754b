"""The simulated human operator: intent through the seven subtasks, tremor, reaction delay,
late switch presses, an occasional slip with a retry.

The operator sees the scene (true geometry and peg pose, as a human watching the rig) and
plans hand targets in the table frame of :mod:`propid.core.sim.plan` (the motion of each
phase: :mod:`propid.core.sim.motion`); the hand impedance of
:class:`propid.core.sim.master.SimMaster` turns a target offset into the contact force it
presses with. It reacts to each perceived change of the subtask (``update(..., label)``) a
motor reaction time late, and presses the segmentation switch at each change late by a
separately drawn reaction time (0.15–0.4 s, press held ``switch_hold_s``).

Plan (subtask numbers of docs/model.md): approach and lower the tilted peg (1) → slide on c_left
toward the hole while rocking ψ (2) → c_left drops past H_l, tip further in sliding the left
side over H_l (3) → c_right meets the right wall; straighten while wedged (4) → below the
seat angle c_left reaches the bottom and the peg seats (5) → rotate flush with the wall and
push (6) → open the gripper and lift away (7). A *slip* (probability ``slip_probability``):
after the first tip-in the operator pulls the peg back out onto the table and slides it into
the hole again in a straight line (the paper's accidental straight slide), then goes on.

All randomness is drawn at :meth:`reset` from the given ``numpy.random.Generator``.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, fields

import numpy as np
from scipy.signal import butter, lfilter

from propid.core.errors import ConfigError
from propid.core.model.properties import Geometry
from propid.core.sim.contact import TableFrame
from propid.core.sim.motion import Intent, MotionPlan, Pose
from propid.core.sim.plan import seat_angle

_DEG = math.pi / 180.0
#: How the operator straightens the seated peg: ``slide`` (the lowest corner slides along the
#: bottom, the right side on the wall: docs/model.md's seat), ``pivot`` (turning about the bottom
#: corner), ``slow`` (``seat_slowdown`` × longer), ``pauses`` (holding still twice).
SEAT_STYLES = ("slide", "pivot", "slow", "pauses")
_TREMOR_RATE = 1000.0  # Hz: the tremor is drawn at 1 kHz
_TREMOR_SECONDS = 60.0


@dataclass(frozen=True)
class OperatorConfig:
    """Ranges (lo, hi) each trial draws from; angles in degrees, lengths in mm, times in s,
    force in N."""

    tilt_deg: tuple[float, float] = (20.0, 35.0)
    rock_amplitude_deg: tuple[float, float] = (5.0, 8.0)
    rock_frequency_hz: tuple[float, float] = (0.5, 1.0)
    slide_speed_mm_s: tuple[float, float] = (11.0, 16.0)
    slide_distance_mm: tuple[float, float] = (38.0, 50.0)
    press_force_n: tuple[float, float] = (0.4, 0.8)
    approach_s: tuple[float, float] = (0.8, 1.2)
    lower_s: tuple[float, float] = (0.5, 0.8)
    insert_one_s: tuple[float, float] = (1.6, 2.4)
    insert_two_s: tuple[float, float] = (1.8, 2.6)
    seat_s: tuple[float, float] = (1.6, 2.4)
    complete_s: tuple[float, float] = (1.2, 1.6)
    lift_s: tuple[float, float] = (0.8, 1.2)
    insertion_tilt_margin_deg: tuple[float, float] = (7.0, 10.0)
    reaction_s: tuple[float, float] = (0.15, 0.3)
    switch_delay_s: tuple[float, float] = (0.15, 0.4)
    switch_hold_s: float = 0.1
    tremor_mm: float = 0.03
    tremor_deg: float = 0.05
    slip_probability: float = 0.3
    retry_back_mm: tuple[float, float] = (8.0, 15.0)
    push_variation: tuple[float, float] = (0.0, 0.0)
    push_frequency_hz: tuple[float, float] = (0.2, 0.8)
    seat_style: str = "slide"
    seat_slowdown: float = 2.5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, tuple):
                ok = (
                    len(v) == 2
                    and all(isinstance(x, (int, float)) and math.isfinite(x) for x in v)
                    and 0 <= v[0] <= v[1]
                )
                if not ok:
                    raise ConfigError(f"operator.{f.name}", "a range (lo, hi), 0 <= lo <= hi", v)
            elif f.name == "seat_style":
                if v not in SEAT_STYLES:
                    raise ConfigError("operator.seat_style", f"one of {SEAT_STYLES}", v)
            elif not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ConfigError(f"operator.{f.name}", "a finite number >= 0", v)
        if self.push_variation[1] >= 1:
            raise ConfigError("operator.push_variation", "fractions < 1", self.push_variation)
        if self.slip_probability > 1:
            raise ConfigError(
                "operator.slip_probability", "a probability in [0, 1]", self.slip_probability
            )


def _tremor(rng: np.random.Generator, scale: float, n: int) -> list[float]:
    """Band-limited (6–12 Hz) physiological tremor, RMS ``scale``, at 1 kHz."""
    b, a = butter(2, [6.0, 12.0], btype="band", fs=_TREMOR_RATE)
    x = lfilter(b, a, rng.standard_normal(n + 500))[500:]
    std = float(np.std(x)) or 1.0
    return (x * (scale / std)).tolist()


class SimOperator:
    """Hand targets (world frame) from the operator's intent; ``update`` is called at 1 kHz.

    The operator perceives the subtask late, moves through its phases (:meth:`_transition`)
    and follows the phase's :class:`propid.core.sim.motion.MotionPlan`, pressing with
    ``press_compliance`` m of target offset per N.
    """

    def __init__(self, geometry: Geometry, config: OperatorConfig, press_compliance: float) -> None:
        self.config = config
        self.geometry = geometry
        self.frame = TableFrame(geometry)
        self.press_compliance = press_compliance  # m of target offset per N of press force
        self.seat_psi = seat_angle(geometry)
        if not math.isfinite(self.seat_psi):
            raise ConfigError("geometry", "a hole the tilted peg can seat in", geometry)

    # ---- set-up -------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator) -> None:
        """Draw a new trial's intent, reaction times and tremor from ``rng``."""
        c = self.config

        def u(r: tuple[float, float]) -> float:
            return float(rng.uniform(r[0], r[1]))

        tilt = u(c.tilt_deg) * _DEG
        rock_amp = u(c.rock_amplitude_deg) * _DEG
        rock_freq = u(c.rock_frequency_hz)
        speed = u(c.slide_speed_mm_s) * 1e-3
        speed_freq = float(rng.uniform(0.2, 0.4))
        distance = u(c.slide_distance_mm) * 1e-3
        self.press0 = u(c.press_force_n) * self.press_compliance
        self.press = self.press0
        durations = {
            "approach": u(c.approach_s),
            "lower": u(c.lower_s),
            "insert_one": u(c.insert_one_s),
            "insert_two": u(c.insert_two_s),
            "seat": u(c.seat_s) * (c.seat_slowdown if c.seat_style == "slow" else 1.0),
            "complete": u(c.complete_s),
            "lift": u(c.lift_s),
        }
        insert_psi = self.seat_psi + u(c.insertion_tilt_margin_deg) * _DEG
        self.slip = bool(rng.uniform() < c.slip_probability)
        intent = Intent(
            tilt,
            rock_amp,
            rock_freq,
            speed,
            speed_freq,
            distance,
            durations,
            insert_psi,
            retry_back=u(c.retry_back_mm) * 1e-3,
        )
        self.motion = MotionPlan(self.geometry, c.seat_style, self.seat_psi, intent)
        self._reactions = rng.uniform(*c.reaction_s, size=64).tolist()
        self._switch_delays = rng.uniform(*c.switch_delay_s, size=64).tolist()
        n = int(_TREMOR_SECONDS * _TREMOR_RATE)
        self._tremor = (
            _tremor(rng, c.tremor_mm * 1e-3, n),
            _tremor(rng, c.tremor_mm * 1e-3, n),
            _tremor(rng, c.tremor_deg * _DEG, n),
        )
        self._reset_state()
        # drawn last and only when asked for: the default trials' draws are unchanged
        self.push_var = self.push_freq = self.push_phase = 0.0
        if c.push_variation[1] > 0.0:
            self.push_var = u(c.push_variation)
            self.push_freq = u(c.push_frequency_hz)
            self.push_phase = float(rng.uniform(0.0, 2.0 * math.pi))
        self._last = self._world(*self.motion.start())

    def _reset_state(self) -> None:
        """Phase, perception and switch state of a trial's start."""
        self._phase = "approach"
        self._t0 = 0.0
        self._p: dict[str, float] = {}
        self._label = 1
        self._perceived = 1
        self._events: deque[tuple[float, int]] = deque()
        self._presses: deque[tuple[float, float]] = deque()
        self._n_react = 0
        self._n_switch = 0
        self.wants_release = False
        self.slipped = False

    def start_pose(self) -> Pose:
        """Initial tip pose (world frame) of remote and master."""
        return self._last

    @property
    def done(self) -> bool:
        """The peg is released and the hand moved away."""
        return self._phase == "done"

    @property
    def phase(self) -> str:
        """The current phase of the plan (``approach`` … ``lift``, ``done``)."""
        return self._phase

    # ---- per-tick ---------------------------------------------------------------------
    def switch(self, t: float) -> bool:
        """Segmentation switch state at time t (s)."""
        pr = self._presses
        while pr and pr[0][1] < t:
            pr.popleft()
        return bool(pr) and pr[0][0] <= t

    def update(self, t: float, step: int, pose: Pose, label: int) -> Pose:
        """Hand target (x, y, θ), world frame, at time t from the true tip pose and the
        current (true) subtask label, which the operator perceives late."""
        if label != self._label:
            self._label = label
            self._events.append((t + self._draw_reaction(), label))
            delay = self._switch_delays[self._n_switch % 64]
            self._n_switch += 1
            start = t + delay
            if self._presses and start < self._presses[-1][1] + 0.05:
                start = self._presses[-1][1] + 0.05
            self._presses.append((start, start + self.config.switch_hold_s))
        ev = self._events
        while ev and ev[0][0] <= t:
            self._perceived = ev.popleft()[1]
        self._transition(t, pose)
        w = 2.0 * math.pi * self.push_freq
        self.press = self.press0 * (1.0 + self.push_var * math.sin(w * t + self.push_phase))
        if self._phase != "done":
            self._last = self._world(*self._target(t - self._t0))
        k = min(step // 10, len(self._tremor[0]) - 1)
        x, y, th = self._last
        return x + self._tremor[0][k], y + self._tremor[1][k], th + self._tremor[2][k]

    # ---- internals ----------------------------------------------------------------------
    def _draw_reaction(self) -> float:
        r = self._reactions[self._n_react % 64]
        self._n_react += 1
        return r

    def _world(self, tu: float, tv: float, psi: float) -> Pose:
        x, y = self.frame.to_world(tu, tv)
        return x, y, psi + self.frame.phi

    def _true_table(self, pose: Pose) -> Pose:
        tu, tv = self.frame.to_table(pose[0], pose[1])
        return tu, tv, pose[2] - self.frame.phi

    def _enter(self, phase: str, t: float, **params: float) -> None:
        self._phase = phase
        self._t0 = t
        self._p = params

    def _transition(self, t: float, pose: Pose) -> None:
        """Enter the next phase when the current one's time is up or the operator perceives
        the subtask it leads to."""
        ph = self._phase
        tau = t - self._t0
        d = self.motion.intent.durations
        seen = self._perceived
        if ph == "approach" and tau >= d["approach"]:
            self._enter("lower", t, u=self.motion.land_u, v0=0.005, psi=self.motion.intent.tilt)
        elif ph == "lower" and (seen == 2 or tau > d["lower"] + 1.5):
            straight = self._p.get("straight", 0.0)
            self._enter("slide", t, u=self._p["u"], psi=self._p["psi"], straight=straight)
        elif ph == "slide" and seen == 3:
            tu, tv, psi = self._true_table(pose)
            if self.slip and not self.slipped:
                self.slipped = True
                self._enter("retract", t, tu=tu, tv=tv, psi=psi)
            else:
                self._enter("insert_one", t, psi=psi, d=self.motion.side_depth(tu, tv, psi))
        elif ph == "retract" and tau >= 1.2:
            self._enter("lower", t, u=self._p["cu"], v0=0.004, psi=self._p["psi"], straight=1.0)
        elif ph == "insert_one" and (seen >= 4 or tau > d["insert_one"] + 1.5):
            self._enter("insert_two", t, psi=self._true_table(pose)[2])
        elif ph == "insert_two" and (seen >= 5 or tau > d["insert_two"] + 1.5):
            self._enter("seat", t, psi=self._true_table(pose)[2])
        elif ph == "seat" and tau >= d["seat"]:
            self._enter("complete", t)
        elif ph == "complete" and (
            (tau >= d["complete"] and seen >= 6) or tau > d["complete"] + 1.5
        ):
            self.wants_release = True
            tu, tv, psi = self._target(tau)
            self._enter("lift", t, tu=tu, tv=tv, psi=psi)
        elif ph == "lift" and tau >= d["lift"] + 0.3:
            self._phase = "done"

    def _target(self, tau: float) -> Pose:
        """Planned tip pose (u, v, ψ) in the table frame, tau s into the current phase."""
        planned = self.motion.target(self._phase, tau, self._p, self.press)
        if planned is None:
            return self.frame.to_table(self._last[0], self._last[1]) + (self._last[2],)
        return planned

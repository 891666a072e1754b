"""The simulated human operator: intent through the seven subtasks, tremor, reaction delay,
late switch presses, an occasional slip with a retry.

The operator sees the scene (true geometry and peg pose, as a human watching the rig) and
plans hand targets in the table frame of :mod:`propid.core.sim.plan`; the hand impedance of
:class:`propid.core.sim.master.SimMaster` turns a target offset into the contact force it
presses with. It reacts to each perceived change of the subtask (``update(..., label)``) a
motor reaction time late, and presses the segmentation switch at each change late by a
separately drawn reaction time (0.15–0.4 s, press held ``switch_hold_s``).

Plan (subtask numbers of MODEL.md): approach and lower the tilted peg (1) → slide on c_left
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
from propid.core.sim.plan import seat_angle, smoothstep, tip_for, wall_depth

_DEG = math.pi / 180.0
#: How the operator straightens the seated peg: ``slide`` (the lowest corner slides along the
#: bottom, the right side on the wall: MODEL.md's seat), ``pivot`` (turning about the bottom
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
    """Hand targets (world frame) from the operator's intent; ``update`` is called at 1 kHz."""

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
        c = self.config

        def u(r: tuple[float, float]) -> float:
            return float(rng.uniform(r[0], r[1]))

        self.tilt = u(c.tilt_deg) * _DEG
        self.rock_amp = u(c.rock_amplitude_deg) * _DEG
        self.rock_freq = u(c.rock_frequency_hz)
        self.speed = u(c.slide_speed_mm_s) * 1e-3
        self.speed_freq = float(rng.uniform(0.2, 0.4))
        self.distance = u(c.slide_distance_mm) * 1e-3
        self.press0 = u(c.press_force_n) * self.press_compliance
        self.press = self.press0
        self.durations = {
            "approach": u(c.approach_s),
            "lower": u(c.lower_s),
            "insert_one": u(c.insert_one_s),
            "insert_two": u(c.insert_two_s),
            "seat": u(c.seat_s) * (c.seat_slowdown if c.seat_style == "slow" else 1.0),
            "complete": u(c.complete_s),
            "lift": u(c.lift_s),
        }
        self.insert_psi = self.seat_psi + u(c.insertion_tilt_margin_deg) * _DEG
        self.slip = bool(rng.uniform() < c.slip_probability)
        self.retry_back = u(c.retry_back_mm) * 1e-3
        self._reactions = rng.uniform(*c.reaction_s, size=64).tolist()
        self._switch_delays = rng.uniform(*c.switch_delay_s, size=64).tolist()
        n = int(_TREMOR_SECONDS * _TREMOR_RATE)
        self._tremor = (
            _tremor(rng, c.tremor_mm * 1e-3, n),
            _tremor(rng, c.tremor_mm * 1e-3, n),
            _tremor(rng, c.tremor_deg * _DEG, n),
        )
        self.land_u = -self.distance
        self.start_c = (self.land_u - 0.015, 0.030)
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
        # drawn last and only when asked for: the default trials' draws are unchanged
        self.push_var = self.push_freq = self.push_phase = 0.0
        if c.push_variation[1] > 0.0:
            self.push_var = u(c.push_variation)
            self.push_freq = u(c.push_frequency_hz)
            self.push_phase = float(rng.uniform(0.0, 2.0 * math.pi))
        self._last = self._world(*self._c_left_target(self.start_c[0], self.start_c[1], self.tilt))

    def start_pose(self) -> tuple[float, float, float]:
        """Initial tip pose (world frame) of remote and master."""
        return self._last

    @property
    def done(self) -> bool:
        return self._phase == "done"

    @property
    def phase(self) -> str:
        return self._phase

    # ---- per-tick ---------------------------------------------------------------------
    def switch(self, t: float) -> bool:
        """Segmentation switch state at time t (s)."""
        pr = self._presses
        while pr and pr[0][1] < t:
            pr.popleft()
        return bool(pr) and pr[0][0] <= t

    def update(
        self, t: float, step: int, pose: tuple[float, float, float], label: int
    ) -> tuple[float, float, float]:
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

    def _world(self, tu: float, tv: float, psi: float) -> tuple[float, float, float]:
        x, y = self.frame.to_world(tu, tv)
        return x, y, psi + self.frame.phi

    def _c_left_target(self, cu: float, cv: float, psi: float) -> tuple[float, float, float]:
        g = self.geometry
        tu, tv = tip_for(cu, cv, psi, -0.5 * g.peg_width, -g.peg_length)
        return tu, tv, psi

    def _true_table(self, pose: tuple[float, float, float]) -> tuple[float, float, float]:
        tu, tv = self.frame.to_table(pose[0], pose[1])
        return tu, tv, pose[2] - self.frame.phi

    def _enter(self, phase: str, t: float, **params: float) -> None:
        self._phase = phase
        self._t0 = t
        self._p = params

    def _transition(self, t: float, pose: tuple[float, float, float]) -> None:
        ph = self._phase
        tau = t - self._t0
        d = self.durations
        seen = self._perceived
        if ph == "approach" and tau >= d["approach"]:
            self._enter("lower", t, u=self.land_u, v0=0.005, psi=self.tilt)
        elif ph == "lower" and (seen == 2 or tau > d["lower"] + 1.5):
            straight = self._p.get("straight", 0.0)
            self._enter("slide", t, u=self._p["u"], psi=self._p["psi"], straight=straight)
        elif ph == "slide" and seen == 3:
            tu, tv, psi = self._true_table(pose)
            if self.slip and not self.slipped:
                self.slipped = True
                self._enter("retract", t, tu=tu, tv=tv, psi=psi)
            else:
                self._enter("insert_one", t, psi=psi, d=self._side_depth(tu, tv, psi))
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

    def _side_depth(self, tu: float, tv: float, psi: float) -> float:
        """Distance d ≥ 0 from the peg bottom to H_l along the left side (tool frame)."""
        c, s = math.cos(psi), math.sin(psi)
        yt = tu * s - tv * c  # H_l − tip = (−tu, −tv) in the tool frame
        return max(0.0, self.geometry.peg_length + yt)

    def _target(self, tau: float) -> tuple[float, float, float]:
        """Planned tip pose (u, v, ψ) in the table frame, tau s into the current phase."""
        match self._phase:
            case "approach":
                return self._plan_approach(tau)
            case "lower":
                return self._plan_lower(tau)
            case "slide":
                return self._plan_slide(tau)
            case "retract":
                return self._plan_retract(tau)
            case "insert_one":
                return self._plan_insert_one(tau)
            case "insert_two":
                return self._plan_insert_two(tau)
            case "seat":
                return self._plan_seat(tau)
            case "complete":
                return self._plan_complete(tau)
            case "lift":
                return self._plan_lift(tau)
        return self.frame.to_table(self._last[0], self._last[1]) + (self._last[2],)

    def _plan_approach(self, tau: float) -> tuple[float, float, float]:
        d = self.durations
        s = smoothstep(tau / d["approach"])
        cu = self.start_c[0] + (self.land_u - self.start_c[0]) * s
        cv = self.start_c[1] + (0.005 - self.start_c[1]) * s
        return self._c_left_target(cu, cv, self.tilt)

    def _plan_lower(self, tau: float) -> tuple[float, float, float]:
        p = self._p
        d = self.durations
        press = self.press
        s = smoothstep(tau / d["lower"])
        return self._c_left_target(p["u"], p["v0"] + (-press - p["v0"]) * s, p["psi"])

    def _plan_slide(self, tau: float) -> tuple[float, float, float]:
        p = self._p
        press = self.press
        w = 2.0 * math.pi * self.speed_freq
        cu = p["u"] + self.speed * (tau + 0.3 * math.sin(w * tau) / w)
        psi = p["psi"]
        if not p["straight"]:
            ramp = min(1.0, tau / 0.3)
            psi += ramp * self.rock_amp * math.sin(2.0 * math.pi * self.rock_freq * tau)
        if cu > 0.0:  # past the edge: tip in, tilting more, the left side onto H_l
            a = min(1.0, cu / 0.003)
            psi += 0.5 * a * max(0.0, self.insert_psi - psi)
            return self._on_corner(psi, min(cu / math.sin(psi), 0.005), press)
        return self._c_left_target(cu, -press, psi)

    def _plan_retract(self, tau: float) -> tuple[float, float, float]:
        g = self.geometry
        p = self._p
        hw = 0.5 * g.peg_width
        s1 = smoothstep(tau / 0.4)
        s2 = smoothstep((tau - 0.4) / 0.8)
        tu = p["tu"]
        tv = p["tv"] + 0.010 * s1
        c0u, c0v = _c_left_of(tu, tv, p["psi"], hw, g.peg_length)
        cu = c0u + (-self.retry_back - c0u) * s2
        cv = c0v + (0.004 - c0v) * s2
        p["cu"] = -self.retry_back
        return self._c_left_target(cu, cv, p["psi"])

    def _plan_insert_one(self, tau: float) -> tuple[float, float, float]:
        g = self.geometry
        p = self._p
        d = self.durations
        press = self.press
        s = smoothstep(tau / d["insert_one"])
        psi = p["psi"] + (self.insert_psi - p["psi"]) * s
        psi += 2.0 * _DEG * math.sin(math.pi * s) * math.sin(2.0 * math.pi * 0.8 * tau)
        dd = p["d"] + (wall_depth(g, self.insert_psi) + 0.0015 - p["d"]) * s
        return self._on_corner(psi, dd, press)

    def _plan_insert_two(self, tau: float) -> tuple[float, float, float]:
        g = self.geometry
        p = self._p
        d = self.durations
        hw = 0.5 * g.peg_width
        press = self.press
        s = smoothstep(tau / d["insert_two"])
        psi = p["psi"] + (self.seat_psi - 0.5 * _DEG - p["psi"]) * s
        tu, tv = tip_for(0.0, 0.0, psi, -hw, wall_depth(g, psi) - g.peg_length)
        return tu + 0.5 * press, tv - press, psi

    def _plan_seat(self, tau: float) -> tuple[float, float, float]:
        p = self._p
        d = self.durations
        press = self.press
        s = smoothstep(self._seat_progress(tau / d["seat"]))
        psi = p["psi"] + (1.0 * _DEG - p["psi"]) * s
        if self.config.seat_style == "pivot":
            return self._pivoted(p["psi"], psi, press)
        return self._seated(psi, press)

    def _plan_complete(self, tau: float) -> tuple[float, float, float]:
        press = self.press
        psi = 1.0 * _DEG - 3.5 * _DEG * smoothstep(tau / 0.4)
        return self._seated(psi, press)

    def _plan_lift(self, tau: float) -> tuple[float, float, float]:
        p = self._p
        d = self.durations
        press = self.press
        s = smoothstep(tau / d["lift"])
        return p["tu"] - 0.5 * press * s, p["tv"] + (0.035 + press) * s, p["psi"]

    def _on_corner(self, psi: float, dd: float, press: float) -> tuple[float, float, float]:
        """Left side on H_l at dd from the bottom, pressed into the corner and down."""
        g = self.geometry
        tu, tv = tip_for(0.0, 0.0, psi, -0.5 * g.peg_width, dd - g.peg_length)
        return tu - 0.5 * press * math.cos(psi), tv - press * (0.5 * math.sin(psi) + 0.7), psi

    def _seat_progress(self, r: float) -> float:
        """Share of the seat done at r of its duration; ``pauses``: held at 1/3 and 2/3 for
        a sixth of the duration each (progress in the other two thirds)."""
        if self.config.seat_style != "pauses":
            return r
        r = min(max(r, 0.0), 1.0)
        for lo, hi, at in ((2 / 9, 3 / 9, 2 / 9), (6 / 9, 7 / 9, 5 / 9)):
            if lo <= r < hi:
                return at * 9 / 7
        held = (min(max(r - 2 / 9, 0.0), 1 / 9)) + (min(max(r - 6 / 9, 0.0), 1 / 9))
        return (r - held) * 9 / 7

    def _pivoted(self, psi0: float, psi: float, press: float) -> tuple[float, float, float]:
        """Turning about the lowest corner where it met the bottom (at ψ0), pressed down."""
        g = self.geometry
        cu = g.hole_width - g.peg_width * math.cos(psi0)
        tu, tv = tip_for(cu, -g.hole_depth, psi, -0.5 * g.peg_width, -g.peg_length)
        return tu + 0.2 * press, tv - press, psi

    def _seated(self, psi: float, press: float) -> tuple[float, float, float]:
        g = self.geometry
        cu = g.hole_width - g.peg_width * math.cos(psi)
        tu, tv = tip_for(cu, -g.hole_depth, psi, -0.5 * g.peg_width, -g.peg_length)
        return tu + 0.5 * press, tv - press, psi


def _c_left_of(tu: float, tv: float, psi: float, hw: float, ln: float) -> tuple[float, float]:
    c, s = math.cos(psi), math.sin(psi)
    return tu - hw * c + ln * s, tv - hw * s - ln * c

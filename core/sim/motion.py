"""The operator's motion plan: the planned tip pose of each phase of the task, in the table
frame of :mod:`propid.core.sim.plan`.

:class:`Intent` holds what a :class:`propid.core.sim.operator.SimOperator` draws for one trial
(tilt, rocking, sliding speed, phase durations, …); :class:`MotionPlan` turns it, the phase,
the time into the phase and the current press offset into a tip target (u, v, ψ): the peg
lowered on c_left, slid and rocked toward the hole, tipped in on H_l, straightened on the
wall, seated, pushed flush and lifted away (subtasks 1–7 of docs/model.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from propid.core.model.properties import Geometry
from propid.core.sim.plan import smoothstep, tip_for, wall_depth

_DEG = math.pi / 180.0

Pose = tuple[float, float, float]


@dataclass(frozen=True)
class Intent:
    """One trial's motion parameters (SI: rad, Hz, m/s, m, s).

    Attributes
    ----------
    tilt : initial tilt ψ of the lowered peg, rad
    rock_amp, rock_freq : rocking of ψ while sliding, rad and Hz
    speed, speed_freq : sliding speed (m/s) and the frequency of its variation (Hz)
    distance : where c_left lands, left of H_l, m
    durations : seconds of each phase, keyed by phase name
    insert_psi : tilt the peg tips in to, rad
    retry_back : how far left of H_l c_left lands again after a slip, m
    """

    tilt: float
    rock_amp: float
    rock_freq: float
    speed: float
    speed_freq: float
    distance: float
    durations: dict[str, float]
    insert_psi: float
    retry_back: float


class MotionPlan:
    """Planned tip pose (u, v, ψ), table frame, of each phase, from the trial's intent.

    Parameters
    ----------
    geometry : the true geometry (the operator sees the scene)
    seat_style : how the seated peg is straightened (``operator.SEAT_STYLES``)
    seat_psi : the seat angle of the geometry, rad (``plan.seat_angle``)
    intent : the trial's drawn motion parameters
    """

    def __init__(self, geometry: Geometry, seat_style: str, seat_psi: float, intent: Intent):
        self.geometry = geometry
        self.seat_style = seat_style
        self.seat_psi = seat_psi
        self.intent = intent
        self.land_u = -intent.distance
        self.start_c = (self.land_u - 0.015, 0.030)

    def start(self) -> Pose:
        """Tip pose of the peg held above the table before the approach."""
        return self.c_left_target(self.start_c[0], self.start_c[1], self.intent.tilt)

    def target(self, phase: str, tau: float, p: dict[str, float], press: float) -> Pose | None:
        """Planned tip pose tau s into ``phase`` (None for a phase without a plan).

        Parameters
        ----------
        phase : the operator's phase
        tau : time since the phase began, s
        p : the phase's parameters (``retract`` records the retry's landing u in ``p["cu"]``)
        press : target offset of the press force, m
        """
        match phase:
            case "approach":
                return self._plan_approach(tau)
            case "lower":
                return self._plan_lower(tau, p, press)
            case "slide":
                return self._plan_slide(tau, p, press)
            case "retract":
                return self._plan_retract(tau, p)
            case "insert_one":
                return self._plan_insert_one(tau, p, press)
            case "insert_two":
                return self._plan_insert_two(tau, p, press)
            case "seat":
                return self._plan_seat(tau, p, press)
            case "complete":
                return self._plan_complete(tau, press)
            case "lift":
                return self._plan_lift(tau, p, press)
        return None

    def c_left_target(self, cu: float, cv: float, psi: float) -> Pose:
        """Tip pose putting the corner c_left at (cu, cv) with tilt ψ."""
        g = self.geometry
        tu, tv = tip_for(cu, cv, psi, -0.5 * g.peg_width, -g.peg_length)
        return tu, tv, psi

    def side_depth(self, tu: float, tv: float, psi: float) -> float:
        """Distance d ≥ 0 from the peg bottom to H_l along the left side (tool frame)."""
        c, s = math.cos(psi), math.sin(psi)
        yt = tu * s - tv * c  # H_l − tip = (−tu, −tv) in the tool frame
        return max(0.0, self.geometry.peg_length + yt)

    # ---- the phases ---------------------------------------------------------------------
    def _plan_approach(self, tau: float) -> Pose:
        d = self.intent.durations
        s = smoothstep(tau / d["approach"])
        cu = self.start_c[0] + (self.land_u - self.start_c[0]) * s
        cv = self.start_c[1] + (0.005 - self.start_c[1]) * s
        return self.c_left_target(cu, cv, self.intent.tilt)

    def _plan_lower(self, tau: float, p: dict[str, float], press: float) -> Pose:
        d = self.intent.durations
        s = smoothstep(tau / d["lower"])
        return self.c_left_target(p["u"], p["v0"] + (-press - p["v0"]) * s, p["psi"])

    def _plan_slide(self, tau: float, p: dict[str, float], press: float) -> Pose:
        i = self.intent
        w = 2.0 * math.pi * i.speed_freq
        cu = p["u"] + i.speed * (tau + 0.3 * math.sin(w * tau) / w)
        psi = p["psi"]
        if not p["straight"]:
            ramp = min(1.0, tau / 0.3)
            psi += ramp * i.rock_amp * math.sin(2.0 * math.pi * i.rock_freq * tau)
        if cu > 0.0:  # past the edge: tip in, tilting more, the left side onto H_l
            a = min(1.0, cu / 0.003)
            psi += 0.5 * a * max(0.0, i.insert_psi - psi)
            return self._on_corner(psi, min(cu / math.sin(psi), 0.005), press)
        return self.c_left_target(cu, -press, psi)

    def _plan_retract(self, tau: float, p: dict[str, float]) -> Pose:
        g = self.geometry
        retry_back = self.intent.retry_back
        hw = 0.5 * g.peg_width
        s1 = smoothstep(tau / 0.4)
        s2 = smoothstep((tau - 0.4) / 0.8)
        tu = p["tu"]
        tv = p["tv"] + 0.010 * s1
        c0u, c0v = _c_left_of(tu, tv, p["psi"], hw, g.peg_length)
        cu = c0u + (-retry_back - c0u) * s2
        cv = c0v + (0.004 - c0v) * s2
        p["cu"] = -retry_back
        return self.c_left_target(cu, cv, p["psi"])

    def _plan_insert_one(self, tau: float, p: dict[str, float], press: float) -> Pose:
        g = self.geometry
        d = self.intent.durations
        insert_psi = self.intent.insert_psi
        s = smoothstep(tau / d["insert_one"])
        psi = p["psi"] + (insert_psi - p["psi"]) * s
        psi += 2.0 * _DEG * math.sin(math.pi * s) * math.sin(2.0 * math.pi * 0.8 * tau)
        dd = p["d"] + (wall_depth(g, insert_psi) + 0.0015 - p["d"]) * s
        return self._on_corner(psi, dd, press)

    def _plan_insert_two(self, tau: float, p: dict[str, float], press: float) -> Pose:
        g = self.geometry
        d = self.intent.durations
        hw = 0.5 * g.peg_width
        s = smoothstep(tau / d["insert_two"])
        psi = p["psi"] + (self.seat_psi - 0.5 * _DEG - p["psi"]) * s
        tu, tv = tip_for(0.0, 0.0, psi, -hw, wall_depth(g, psi) - g.peg_length)
        return tu + 0.5 * press, tv - press, psi

    def _plan_seat(self, tau: float, p: dict[str, float], press: float) -> Pose:
        d = self.intent.durations
        s = smoothstep(self._seat_progress(tau / d["seat"]))
        psi = p["psi"] + (1.0 * _DEG - p["psi"]) * s
        if self.seat_style == "pivot":
            return self._pivoted(p["psi"], psi, press)
        return self._seated(psi, press)

    def _plan_complete(self, tau: float, press: float) -> Pose:
        psi = 1.0 * _DEG - 3.5 * _DEG * smoothstep(tau / 0.4)
        return self._seated(psi, press)

    def _plan_lift(self, tau: float, p: dict[str, float], press: float) -> Pose:
        d = self.intent.durations
        s = smoothstep(tau / d["lift"])
        return p["tu"] - 0.5 * press * s, p["tv"] + (0.035 + press) * s, p["psi"]

    # ---- geometric helpers ----------------------------------------------------------------
    def _on_corner(self, psi: float, dd: float, press: float) -> Pose:
        """Left side on H_l at dd from the bottom, pressed into the corner and down."""
        g = self.geometry
        tu, tv = tip_for(0.0, 0.0, psi, -0.5 * g.peg_width, dd - g.peg_length)
        return tu - 0.5 * press * math.cos(psi), tv - press * (0.5 * math.sin(psi) + 0.7), psi

    def _seat_progress(self, r: float) -> float:
        """Share of the seat done at r of its duration; ``pauses``: held at 1/3 and 2/3 for
        a sixth of the duration each (progress in the other two thirds)."""
        if self.seat_style != "pauses":
            return r
        r = min(max(r, 0.0), 1.0)
        for lo, hi, at in ((2 / 9, 3 / 9, 2 / 9), (6 / 9, 7 / 9, 5 / 9)):
            if lo <= r < hi:
                return at * 9 / 7
        held = (min(max(r - 2 / 9, 0.0), 1 / 9)) + (min(max(r - 6 / 9, 0.0), 1 / 9))
        return (r - held) * 9 / 7

    def _pivoted(self, psi0: float, psi: float, press: float) -> Pose:
        """Turning about the lowest corner where it met the bottom (at ψ0), pressed down."""
        g = self.geometry
        cu = g.hole_width - g.peg_width * math.cos(psi0)
        tu, tv = tip_for(cu, -g.hole_depth, psi, -0.5 * g.peg_width, -g.peg_length)
        return tu + 0.2 * press, tv - press, psi

    def _seated(self, psi: float, press: float) -> Pose:
        """Lowest corner on the bottom, right side on the right wall, at tilt ψ, pressed."""
        g = self.geometry
        cu = g.hole_width - g.peg_width * math.cos(psi)
        tu, tv = tip_for(cu, -g.hole_depth, psi, -0.5 * g.peg_width, -g.peg_length)
        return tu + 0.5 * press, tv - press, psi


def _c_left_of(tu: float, tv: float, psi: float, hw: float, ln: float) -> tuple[float, float]:
    """Corner c_left of a peg with tip at (tu, tv), tilt ψ, half-width hw and length ln."""
    c, s = math.cos(psi), math.sin(psi)
    return tu - hw * c + ln * s, tv - hw * s - ln * c

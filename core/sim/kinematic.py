"""Synthetic kinematic peg-in-hole trials at 50 Hz (test and bench data; docs/model.md).

Each subtask's samples satisfy its contacts' constraints exactly (before noise): the motion is
built in the table frame (u along the table, v along its normal, origin at the hole's
top-left corner H_l, so the table is v = 0, the hole u ∈ [0, W_h], its bottom v = −D) and
mapped to the world frame by the table's slope. Subtasks (docs/model.md table):

1. carry: straight-line free motion at a fixed tilt with a pause, then lowering onto the table;
2. slide: the left bottom corner c_left on the table, sliding right to H_l while rocking θ;
3. insert_one: the peg's left side on H_l, sliding down while tilting until c_right meets the
   right wall;
4. insert_two: left side on H_l and c_right on the right wall, straightening until c_left
   reaches the bottom;
5. seat: c_right on the wall and c_left on the bottom, straightening to θ = atan M;
6. complete: flush against the right wall, held still (a pause under load);
7. release: the push ends and the tip backs off.

Optionally a retry (insert_one abandoned: lift out, carry back, slide again) and
PHANToM-class noise (position white noise + 0.03 mm quantisation, angle noise + resolution).
The force estimate is fy ≈ −contact_force in contact (< −0.2 N), ≈ 0 in free motion; the
operator's switch is pressed late by a reaction time at each true subtask change. An
uncalibrated rig (issue 9's evaluation) adds a push varying by ``push_variation`` at
``push_hz``, Coulomb friction ``friction`` on the slide, the wrench's moment about the tip,
and the pose displaced along that force estimate by ``compliance`` (m/N) and
``angular_compliance`` (rad/(N·m)) before the encoders.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from propid.core.errors import ConfigError
from propid.core.model.properties import REFERENCE_GEOMETRY, Geometry
from propid.core.stream.sample import FLOAT_FIELDS, Sample

PERIOD_NS = 20_000_000  # 50 Hz
_OUTLIER_M = 2.0e-3  # std of an outlier's position error (m)


@dataclass(frozen=True)
class KinematicConfig:
    """A kinematic trial; lengths in metres, angles in radians, times in seconds."""

    geometry: Geometry = REFERENCE_GEOMETRY
    seed: int = 0
    noise: bool = True
    pos_noise: float = 1.0e-5
    pos_quant: float = 3.0e-5
    angle_noise: float = 1.0e-4
    angle_quant: float = math.radians(0.05)
    force_noise: float = 0.03
    contact_force: float = 1.0
    slide_tilt: float = 0.45
    rock_amplitude: float = 0.15
    rock_hz: float = 0.8
    slide_s: float = 4.0
    insert_one_s: float = 2.0
    insert_two_s: float = 2.0
    seat_s: float = 2.0
    complete_s: float = 1.5
    release_s: float = 1.5
    carry_s: float = 2.0
    pause_s: float = 0.5
    retry: bool = False
    reaction_s: tuple[float, float] = (0.15, 0.4)
    start_ns: int = 0
    push_variation: float = 0.0
    push_hz: float = 0.5
    friction: float = 0.0
    compliance: float = 0.0
    angular_compliance: float = 0.0
    outliers: float = 0.0

    def __post_init__(self) -> None:
        for key in ("push_variation", "push_hz", "friction", "compliance", "angular_compliance",
                    "outliers"):  # fmt: skip
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"kinematic.{key}", "a finite number ≥ 0", v)
        if self.push_variation >= 1.0:
            raise ConfigError("kinematic.push_variation", "< 1 (of the mean push)",
                              self.push_variation)  # fmt: skip
        g = self.geometry
        if abs(g.hole_corner_y - (g.table_slope * g.hole_corner_x + g.table_offset)) > 1e-9:
            raise ConfigError(
                "kinematic.geometry.hole_corner_y", "β = M α + B (corner on the table)", g
            )
        for key in ("slide_s", "insert_one_s", "insert_two_s", "seat_s", "complete_s"):
            if getattr(self, key) < 1.0:
                raise ConfigError(
                    f"kinematic.{key}", "≥ 1 s (a window is 0.6 s)", getattr(self, key)
                )


@dataclass
class Trial:
    """Samples with the true subtask (1..7) per sample and the true geometry."""

    samples: list[Sample]
    subtask: np.ndarray
    geometry: Geometry
    config: KinematicConfig = field(repr=False)

    def intervals(self) -> dict[int, list[tuple[int, int]]]:
        """True (start_ns, end_ns) runs of each subtask."""
        out: dict[int, list[tuple[int, int]]] = {}
        st = self.subtask
        i = 0
        while i < len(st):
            j = i
            while j + 1 < len(st) and st[j + 1] == st[i]:
                j += 1
            out.setdefault(int(st[i]), []).append(
                (self.samples[i].stamp_ns, self.samples[j].stamp_ns)
            )
            i = j + 1
        return out


def _tip_from_left(cu: np.ndarray, cv: np.ndarray, th: np.ndarray, w: float, length: float):
    """Tip (u, v) with the bottom-left corner at (cu, cv): tip = c − R(θ)(−w/2, −L)."""
    c, s = np.cos(th), np.sin(th)
    return cu + 0.5 * w * c - length * s, cv + 0.5 * w * s + length * c


def _bottom_angle(w: float, wh: float, d: float) -> float:
    """θ' where, with the left side on H_l and c_right on the wall, c_left is at depth D."""
    lo, hi = 1e-3, 1.5

    def f(t: float) -> float:
        return (wh - w * math.cos(t)) / math.tan(t) - d

    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if f(mid) > 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


class _Builder:
    def __init__(self, dt: float) -> None:
        self.dt = dt
        self.u: list[np.ndarray] = []
        self.v: list[np.ndarray] = []
        self.th: list[np.ndarray] = []
        self.label: list[np.ndarray] = []
        self.contact: list[np.ndarray] = []

    def n(self, seconds: float) -> int:
        return max(int(round(seconds / self.dt)), 1)

    def add(self, u, v, th, label: int, contact: bool) -> None:
        n = len(u)
        self.u.append(np.asarray(u, float))
        self.v.append(np.asarray(v, float))
        self.th.append(np.asarray(th, float))
        self.label.append(np.full(n, label, dtype=np.int64))
        self.contact.append(np.full(n, contact, dtype=bool))

    def last(self) -> tuple[float, float, float]:
        return float(self.u[-1][-1]), float(self.v[-1][-1]), float(self.th[-1][-1])

    def line(self, end: tuple[float, float, float], seconds: float, label: int) -> None:
        """Straight-line free motion (smooth in time) from the last pose to ``end``."""
        u0, v0, t0 = self.last()
        n = self.n(seconds)
        s = np.arange(1, n + 1) / n
        s = 0.5 - 0.5 * np.cos(np.pi * s)
        self.add(
            u0 + (end[0] - u0) * s, v0 + (end[1] - v0) * s, t0 + (end[2] - t0) * s, label, False
        )

    def pause(self, seconds: float, label: int, contact: bool) -> None:
        u0, v0, t0 = self.last()
        n = self.n(seconds)
        self.add(np.full(n, u0), np.full(n, v0), np.full(n, t0), label, contact)


def _approach(b: _Builder, cfg: KinematicConfig, th0: float, first: bool) -> None:
    g = cfg.geometry
    w, length = g.peg_width, g.peg_length
    u_s = -0.060
    hu, hv = _tip_from_left(np.array([u_s]), np.array([0.004]), np.array([th0]), w, length)
    if first:
        su, sv = _tip_from_left(np.array([-0.120]), np.array([0.060]), np.array([th0]), w, length)
        b.add(np.array([su[0]]), np.array([sv[0]]), np.array([th0]), 1, False)
    mid = b.last()
    half = (0.5 * (mid[0] + hu[0]), 0.5 * (mid[1] + hv[0]), th0)
    b.line(half, 0.5 * cfg.carry_s, 1)
    b.pause(cfg.pause_s, 1, False)
    b.line((hu[0], hv[0], th0), 0.5 * cfg.carry_s, 1)
    tu, tv = _tip_from_left(np.array([u_s]), np.array([0.0]), np.array([th0]), w, length)
    b.line((tu[0], tv[0], th0), 0.4, 1)


def _slide(b: _Builder, cfg: KinematicConfig, th0: float) -> float:
    g = cfg.geometry
    n = b.n(cfg.slide_s)
    t = np.arange(1, n + 1) * b.dt
    cu = -0.060 + 0.060 * (np.arange(1, n + 1) / n)
    th = th0 + cfg.rock_amplitude * np.sin(2.0 * np.pi * cfg.rock_hz * t)
    u, v = _tip_from_left(cu, np.zeros(n), th, g.peg_width, g.peg_length)
    b.add(u, v, th, 2, True)
    return float(th[-1])


def _insert_one(b: _Builder, cfg: KinematicConfig, th_a: float, th_b: float, frac: float) -> None:
    g = cfg.geometry
    w, length, wh = g.peg_width, g.peg_length, g.hole_width
    s_b = (wh - w * math.cos(th_b)) / math.sin(th_b)
    n = b.n(cfg.insert_one_s * frac)
    k = np.arange(1, n + 1) / b.n(cfg.insert_one_s)
    th = th_a + (th_b - th_a) * k
    s = s_b * k
    cu, cv = s * np.sin(th), -s * np.cos(th)
    u, v = _tip_from_left(cu, cv, th, w, length)
    b.add(u, v, th, 3, True)


def _insert_two(b: _Builder, cfg: KinematicConfig, th_b: float, th_c: float) -> None:
    g = cfg.geometry
    w, length, wh = g.peg_width, g.peg_length, g.hole_width
    n = b.n(cfg.insert_two_s)
    th = th_b + (th_c - th_b) * (np.arange(1, n + 1) / n)
    s = (wh - w * np.cos(th)) / np.sin(th)
    u, v = _tip_from_left(s * np.sin(th), -s * np.cos(th), th, w, length)
    b.add(u, v, th, 4, True)


def _seat(b: _Builder, cfg: KinematicConfig, th_c: float) -> None:
    g = cfg.geometry
    w, length, wh, d = g.peg_width, g.peg_length, g.hole_width, g.hole_depth
    n = b.n(cfg.seat_s)
    th = th_c * (1.0 - np.arange(1, n + 1) / n)
    u, v = _tip_from_left(wh - w * np.cos(th), np.full(n, -d), th, w, length)
    b.add(u, v, th, 5, True)


def kinematic_trial(config: KinematicConfig | None = None) -> Trial:
    """One seeded synthetic trial (see the module docstring)."""
    cfg = config or KinematicConfig()
    g = cfg.geometry
    rng = np.random.default_rng(cfg.seed)
    b = _path(cfg)
    u = np.concatenate(b.u)
    v = np.concatenate(b.v)
    th = np.concatenate(b.th)
    label = np.concatenate(b.label)
    contact = np.concatenate(b.contact).astype(float)
    n = len(u)
    # World frame: p = H_l + R(φ) (u, v), θ = θ' + φ, φ = atan M.
    phi = math.atan(g.table_slope)
    cp, sp = math.cos(phi), math.sin(phi)
    x = g.hole_corner_x + cp * u - sp * v
    y = g.hole_corner_y + sp * u + cp * v
    theta = th + phi
    dt = b.dt
    vx, vy, om = np.gradient(x, dt), np.gradient(y, dt), np.gradient(theta, dt)
    # Contact force: the push ramps over ~0.1 s (first-order, 5-sample time constant).
    ramp = np.empty(n)
    acc = 0.0
    for i in range(n):
        acc += 0.35 * (contact[i] - acc)
        ramp[i] = acc
    fy = -cfg.contact_force * ramp
    fx = -0.3 * cfg.contact_force * ramp * np.sign(vx)
    tq = np.zeros(n)
    if _wrenched(cfg):
        x, y, theta, fx, fy, tq = _wrench(cfg, label, x, y, theta, fy, dt)
    if cfg.noise:
        x = _quant(x + rng.normal(0.0, cfg.pos_noise, n), cfg.pos_quant)
        y = _quant(y + rng.normal(0.0, cfg.pos_noise, n), cfg.pos_quant)
        theta = _quant(theta + rng.normal(0.0, cfg.angle_noise, n), cfg.angle_quant)
        fx = fx + rng.normal(0.0, cfg.force_noise, n)
        fy = fy + rng.normal(0.0, cfg.force_noise, n)
        tq = tq + rng.normal(0.0, 0.1 * cfg.force_noise, n)
    switch = _switch_presses(label, cfg, rng, dt)
    if cfg.outliers > 0.0:  # gross position errors (2 mm std) on a share of the samples
        bad = rng.random(n) < cfg.outliers
        x = np.where(bad, x + rng.normal(0.0, _OUTLIER_M, n), x)
        y = np.where(bad, y + rng.normal(0.0, _OUTLIER_M, n), y)
    stamps = cfg.start_ns + PERIOD_NS * np.arange(n, dtype=np.int64)
    cols = dict(zip(FLOAT_FIELDS, (x, y, theta, vx, vy, om, fx, fy, tq), strict=True))
    samples = [
        Sample(int(stamps[i]), **{k: float(v[i]) for k, v in cols.items()}, switch=bool(switch[i]))
        for i in range(n)
    ]
    return Trial(samples, label, g, cfg)


def _wrenched(cfg: KinematicConfig) -> bool:
    return bool(cfg.push_variation or cfg.friction or cfg.compliance or cfg.angular_compliance)


def _wrench(
    cfg: KinematicConfig,
    label: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    fy: np.ndarray,
    dt: float,
) -> tuple[np.ndarray, ...]:
    """An uncalibrated rig's force estimate and measured pose (issue 9's evaluation): the
    push N varies by ``push_variation`` at ``push_hz``; on the slide it balances the
    table's reaction, normal N and Coulomb friction μN against the lowest-left corner's
    velocity along the table (F = −N n + μN sgn(v_c) t, core/ident/friction.py), elsewhere
    it is vertical; the torque is that force's moment about the tip at that corner; the
    pose is displaced along it by the arm's compliance (X + c·fx, Y + c·fy, θ + c_θ·τ:
    docs/model.md, sensing), before the encoders."""
    g = cfg.geometry
    t = np.arange(len(x)) * dt
    push = -fy * (1.0 + cfg.push_variation * np.sin(2.0 * math.pi * cfg.push_hz * t))
    c, s = np.cos(theta), np.sin(theta)
    rx = -0.5 * g.peg_width * c + g.peg_length * s  # the lowest-left corner from the tip
    ry = -0.5 * g.peg_width * s - g.peg_length * c
    phi = math.atan(g.table_slope)
    tx, ty = math.cos(phi), math.sin(phi)  # the table's tangent; its normal (−ty, tx)
    sgn = np.sign(np.gradient(x + rx, dt) * tx + np.gradient(y + ry, dt) * ty)
    slide = label == 2
    mu = np.where(slide, cfg.friction * sgn, 0.0)
    fx = np.where(slide, push * (ty + mu * tx), 0.0)
    fy = np.where(slide, push * (-tx + mu * ty), -push)
    tq = rx * fy - ry * fx
    return (x + cfg.compliance * fx, y + cfg.compliance * fy,
            theta + cfg.angular_compliance * tq, fx, fy, tq)  # fmt: skip


def _path(cfg: KinematicConfig) -> _Builder:
    """The trial's motion in the table frame, subtask by subtask (with a retry if asked)."""
    g = cfg.geometry
    b = _Builder(PERIOD_NS * 1e-9)
    th0 = cfg.slide_tilt
    th_b = 0.8
    th_c = _bottom_angle(g.peg_width, g.hole_width, g.hole_depth)
    if not th_c < th_b:
        raise ConfigError("kinematic.geometry", "a hole deep enough for a 2-contact phase", g)
    _approach(b, cfg, th0, first=True)
    th_a = _slide(b, cfg, th0)
    if cfg.retry:
        _insert_one(b, cfg, th_a, th_b, 0.5)
        u0, v0, t0 = b.last()
        b.line((u0 - 0.01, v0 + 0.03, th0), 1.0, 1)
        _approach(b, cfg, th0, first=False)
        th_a = _slide(b, cfg, th0)
    _insert_one(b, cfg, th_a, th_b, 1.0)
    _insert_two(b, cfg, th_b, th_c)
    _seat(b, cfg, th_c)
    b.pause(cfg.complete_s, 6, True)
    u0, v0, t0 = b.last()
    b.pause(0.3, 7, False)
    b.line((u0, v0 + 0.005, t0), cfg.release_s, 7)
    return b


def _switch_presses(
    label: np.ndarray, cfg: KinematicConfig, rng: np.random.Generator, dt: float
) -> np.ndarray:
    """The operator's switch: pressed for 3 samples a reaction time after each change."""
    switch = np.zeros(label.size, dtype=bool)
    changes = np.nonzero(np.diff(label))[0] + 1
    lo, hi = cfg.reaction_s
    for i in changes.tolist():
        j = int(i + round(rng.uniform(lo, hi) / dt))
        switch[j : j + 3] = True
    return switch


def _quant(a: np.ndarray, q: float) -> np.ndarray:
    return np.round(a / q) * q if q > 0 else a


def kinematic_stream(n_trials: int, seed: int = 0, **kwargs: object) -> Iterator[Sample]:
    """Consecutive trials (seeds seed, seed+1, …) with continuous stamps: a long stream."""
    start = 0
    for k in range(n_trials):
        cfg = KinematicConfig(seed=seed + k, start_ns=start, **kwargs)  # type: ignore[arg-type]
        trial = kinematic_trial(cfg)
        yield from trial.samples
        start = trial.samples[-1].stamp_ns + PERIOD_NS

"""A whole simulated teleoperation trial, stepped at 10 kHz: operator → master → bilateral
PD (eq. 8) → remote arm with contacts; raw and truth blocks out (core/raw.py contracts).

    trial = SimulatedTrial(TrialConfig(seed=3, randomise=True))
    while not trial.done:
        raw, truth = trial.run_block(100)

Everything random is drawn from ``numpy.random.default_rng(seed)`` at :meth:`reset`, so the
same config gives a bit-identical raw stream.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from propid.core.control.law import BilateralPD, ControlGains
from propid.core.errors import ConfigError
from propid.core.model.properties import REFERENCE_GEOMETRY, Geometry
from propid.core.sim.contact import ContactConfig
from propid.core.sim.master import HandConfig, SimMaster
from propid.core.sim.operator import OperatorConfig, SimOperator
from propid.core.sim.plan import seat_angle
from propid.core.sim.truth import SubtaskTracker
from propid.core.sim.world import DT, ArmConfig, RemoteArm
from propid.core.stream.raw import CONTROL_PERIOD_NS, RAW_FIELDS, RawBlock, TruthBlock
from propid.core.stream.sample import Sample

#: Ranges of ``randomise=True`` around the reference rig (half-widths, SI), β = Mα + B.
RANDOM_RANGES: dict[str, float] = {
    "peg_width": 0.001,
    "peg_length": 0.003,
    "table_slope": 0.05,
    "table_offset": 0.005,
    "hole_corner_x": 0.005,
    "hole_width": 0.002,
    "hole_depth": 0.002,
}
_SEAT_RANGE = (math.radians(24.0), math.radians(42.0))  # randomised geometries
_SEAT_LIMITS = (math.radians(15.0), math.radians(45.0))  # a given geometry
_OPERATOR_TICK = 10  # the operator updates its hand target every 10 steps (1 kHz)


@dataclass
class TrialConfig:
    """One trial: seed, geometry (None → reference, or randomised when ``randomise``),
    controller gains, remote/master device, hand, contact and operator parameters."""

    seed: int = 0
    geometry: Geometry | None = None
    randomise: bool = False
    gains: ControlGains = field(default_factory=ControlGains)
    arm: ArmConfig = field(default_factory=ArmConfig)
    master: ArmConfig = field(default_factory=ArmConfig)
    hand: HandConfig = field(default_factory=HandConfig)
    contact: ContactConfig = field(default_factory=ContactConfig)
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    max_seconds: float = 60.0

    def __post_init__(self) -> None:
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError("trial.seed", "an integer >= 0", self.seed)
        if self.geometry is not None:
            g = self.geometry
            if not isinstance(g, Geometry):
                raise ConfigError("trial.geometry", "a Geometry or None", g)
            if abs(g.hole_corner_y - (g.table_slope * g.hole_corner_x + g.table_offset)) > 1e-6:
                raise ConfigError(
                    "trial.geometry.hole_corner_y", "the hole corner on the table, β = Mα + B", g
                )
            psi = seat_angle(g)
            if not (math.isfinite(psi) and _SEAT_LIMITS[0] <= psi <= _SEAT_LIMITS[1]):
                raise ConfigError(
                    "trial.geometry",
                    "a hole the operator's tilted insertion fits (seat angle ψ* where "
                    "(W_h − w cos ψ) cot ψ = D, within 15°..45°)",
                    g,
                )
        if not (isinstance(self.max_seconds, (int, float)) and self.max_seconds > 0):
            raise ConfigError("trial.max_seconds", "a number > 0", self.max_seconds)


def _hole_in_table(
    w: float, length: float, m: float, b: float, alpha: float, wh: float, depth: float
) -> Geometry:
    """The geometry of a peg (w, L) and a hole of width W_h and depth D whose top-left
    corner α lies on the table y = M x + B (β = M α + B, ρ = α + M β + W_h √(1+M²)); SI."""
    beta = m * alpha + b
    return Geometry(
        peg_width=w,
        peg_length=length,
        table_slope=m,
        table_offset=b,
        hole_corner_x=alpha,
        hole_corner_y=beta,
        hole_right_wall=alpha + m * beta + wh * math.sqrt(1.0 + m * m),
        hole_depth=depth,
    )


def random_geometry(rng: np.random.Generator) -> Geometry:
    """A geometry within RANDOM_RANGES of the reference whose seat angle ψ* lies in
    24°..42° (so the operator's insertion plan exists); deterministic in ``rng``."""
    ref = REFERENCE_GEOMETRY
    while True:
        d = {k: float(rng.uniform(-h, h)) for k, h in RANDOM_RANGES.items()}
        m = d["table_slope"]
        b = ref.table_offset + d["table_offset"]
        alpha = ref.hole_corner_x + d["hole_corner_x"]
        g = _hole_in_table(
            ref.peg_width + d["peg_width"], ref.peg_length + d["peg_length"], m, b, alpha,
            ref.hole_width + d["hole_width"], ref.hole_depth + d["hole_depth"],
        )  # fmt: skip
        if _SEAT_RANGE[0] <= seat_angle(g) <= _SEAT_RANGE[1]:
            return g


#: Ranges of :func:`wide_geometry` (SI; the hole width and depth relative to the peg's):
#: the kinds of rig an independent evaluation draws, far beyond ``RANDOM_RANGES``.
WIDE_RANGES: dict[str, tuple[float, float]] = {
    "peg_width": (0.008, 0.020),
    "peg_length": (0.040, 0.070),
    "table_slope": (-0.05, 0.05),
    "hole_width_per_peg_width": (1.6, 2.4),
    "hole_depth_per_peg_length": (0.3, 0.8),
}


def wide_geometry(rng: np.random.Generator) -> Geometry:
    """A geometry drawn from ``WIDE_RANGES`` (table offset and hole corner within
    ``RANDOM_RANGES`` of the reference) whose seat angle ψ* lies in 15°..45°, the range a
    given geometry must meet; deterministic in ``rng``."""
    ref = REFERENCE_GEOMETRY
    r = WIDE_RANGES
    while True:
        w, length, m = (float(rng.uniform(*r[k])) for k in ("peg_width", "peg_length",
                                                              "table_slope"))  # fmt: skip
        b = ref.table_offset + float(rng.uniform(-1, 1)) * RANDOM_RANGES["table_offset"]
        alpha = ref.hole_corner_x + float(rng.uniform(-1, 1)) * RANDOM_RANGES["hole_corner_x"]
        wh = w * float(rng.uniform(*r["hole_width_per_peg_width"]))
        depth = length * float(rng.uniform(*r["hole_depth_per_peg_length"]))
        g = _hole_in_table(w, length, m, b, alpha, wh, depth)
        psi = seat_angle(g)
        if math.isfinite(psi) and _SEAT_LIMITS[0] <= psi <= _SEAT_LIMITS[1]:
            return g


class SimulatedTrial:
    """The stepped simulated rig (see module docstring)."""

    def __init__(self, config: TrialConfig) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Back to step 0 with all randomness redrawn from the seed."""
        c = self.config
        rng = np.random.default_rng(c.seed)
        if c.geometry is not None:
            self._geometry = c.geometry
        elif c.randomise:
            self._geometry = random_geometry(rng)
        else:
            self._geometry = REFERENCE_GEOMETRY
        compliance = 1.0 / c.hand.stiffness if c.hand.stiffness > 0 else 0.0
        compliance += 1.0 / c.gains.kp_y if c.gains.kp_y > 0 else 0.0
        compliance += 1.0 / c.arm.stiffness
        self.operator = SimOperator(self._geometry, c.operator, compliance)
        self.operator.reset(rng)
        self.remote = RemoteArm(self._geometry, c.arm, c.contact)
        self.master = SimMaster(c.master, c.hand)
        x, y, th = self.operator.start_pose()
        self.remote.reset(x, y, th)
        self.master.reset(x, y, th)
        self.controller = BilateralPD(c.gains)
        self.tracker = SubtaskTracker()
        self.steps = 0
        self.seq = 0
        self._hand = (x, y, th)
        self._cols: list[list[float]] = [[] for _ in RAW_FIELDS]
        self._switch: list[bool] = []
        self._subtask: list[int] = []
        self._mask: list[int] = []
        self._block_start = 0

    @property
    def geometry(self) -> Geometry:
        """The true geometry of this trial."""
        return self._geometry

    @property
    def done(self) -> bool:
        """The operator has released the peg and moved away (or max_seconds elapsed)."""
        return self.operator.done or self.steps * DT >= self.config.max_seconds

    @property
    def completed(self) -> bool:
        """The operator finished the task (not merely cut off by max_seconds)."""
        return self.operator.done

    @property
    def time(self) -> float:
        """Simulated time of the next step, s."""
        return self.steps * DT

    def step(self) -> None:
        """One 10 kHz control step; its sample is buffered for the next block."""
        k = self.steps
        remote = self.remote
        master = self.master
        op = self.operator
        label = self.tracker.label
        if k % _OPERATOR_TICK == 0:
            self._hand = op.update(k * DT, k, (remote.x, remote.y, remote.th), label)
            if op.wants_release and not remote.released:
                remote.release()
        m = master.read()
        r = remote.read()
        f = self.controller.update(m, r)
        master.command(-f[0], -f[1], -f[2])
        remote.command(f[0], f[1], f[2])
        hx, hy, hth = self._hand
        master.advance(hx, hy, hth)
        remote.advance()
        cols = self._cols
        for i in range(6):
            cols[i].append(m[i] if i < 3 else r[i - 3])
        for i in range(3):
            cols[6 + i].append(r[3 + i])
            cols[9 + i].append(f[i])
        self._switch.append(op.switch(k * DT))
        self._subtask.append(label)
        self._mask.append(remote.mask)
        self.tracker.update(remote.mask, remote.released)
        self.steps = k + 1

    def run_block(self, n: int = 100) -> tuple[RawBlock, TruthBlock]:
        """Run n steps and return them as one raw block and its truth block."""
        if n < 1:
            raise ConfigError("run_block.n", "an integer >= 1", n)
        for _ in range(n):
            self.step()
        return self.take_block()

    def take_block(self) -> tuple[RawBlock, TruthBlock]:
        """Pack the buffered steps (at least one) into a block pair and clear the buffer."""
        stamp = self._block_start * CONTROL_PERIOD_NS
        columns = {
            name: np.asarray(col, dtype=np.float64)
            for name, col in zip(RAW_FIELDS, self._cols, strict=True)
        }
        raw = RawBlock(stamp, self.seq, columns, np.asarray(self._switch, dtype=bool))
        truth = TruthBlock(
            stamp,
            self.seq,
            np.asarray(self._subtask, dtype=np.int64),
            np.asarray(self._mask, dtype=np.int64),
            self._geometry,
        )
        self.seq += 1
        self._block_start = self.steps
        self._cols = [[] for _ in RAW_FIELDS]
        self._switch = []
        self._subtask = []
        self._mask = []
        return raw, truth


def run_trial(config: TrialConfig, block: int = 100) -> Iterator[tuple[RawBlock, TruthBlock]]:
    """The whole trial, block by block, until the operator is done."""
    trial = SimulatedTrial(config)
    while not trial.done:
        yield trial.run_block(block)


def decimate_simple(
    blocks: Iterable[RawBlock | tuple[RawBlock, TruthBlock]], factor: int = 200
) -> list[Sample]:
    """Plain 10 kHz → 50 Hz decimation for tests: the mean of each run of ``factor`` steps
    (stamped at the run's centre step), switch pressed if pressed anywhere in the run. Not
    the streaming anti-alias decimator of the pipeline."""
    parts: dict[str, list[np.ndarray]] = {name: [] for name in RAW_FIELDS}
    switches: list[np.ndarray] = []
    start: int | None = None
    for b in blocks:
        raw = b[0] if isinstance(b, tuple) else b
        if start is None:
            start = raw.stamp_ns
        for name in RAW_FIELDS:
            parts[name].append(raw.columns[name])
        switches.append(raw.switch)
    if start is None:
        return []
    cols = {k: np.concatenate(v) for k, v in parts.items()}
    sw = np.concatenate(switches)
    n = (sw.shape[0] // factor) * factor
    mean = {k: v[:n].reshape(-1, factor).mean(axis=1) for k, v in cols.items()}
    pressed = np.asarray(sw[:n].reshape(-1, factor).any(axis=1))
    out = []
    for j in range(n // factor):
        out.append(
            Sample(
                stamp_ns=int(start + (j * factor + factor // 2) * CONTROL_PERIOD_NS),
                x=float(mean["remote_x"][j]),
                y=float(mean["remote_y"][j]),
                theta=float(mean["remote_theta"][j]),
                vx=float(mean["remote_vx"][j]),
                vy=float(mean["remote_vy"][j]),
                omega=float(mean["remote_omega"][j]),
                fx=float(mean["fx"][j]),
                fy=float(mean["fy"][j]),
                torque=float(mean["torque"][j]),
                switch=bool(pressed[j]),
            )
        )
    return out

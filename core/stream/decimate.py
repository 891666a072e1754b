"""Streaming 10 kHz → 50 Hz decimation of raw blocks into samples (docs/design.md 'decimator').

``mode="filter"``: a two-stage FIR polyphase decimator, designed once:

* stage 1 at 10 kHz: 41-tap linear-phase equiripple (``scipy.signal.remez``), pass 0–25 Hz,
  stop ≥ 475 Hz, unit DC gain; keep every 20th step (→ 500 Hz). Delay 20 steps (2 ms).
* stage 2 at 500 Hz: 61-tap *low-delay* FIR, a complex weighted least-squares design
  (Lawson iterations towards minimax) of H(f) ≈ exp(−j2πf·τ) on 0–5 Hz and 0 from 25 Hz,
  constrained to unit DC gain (Σh = 1) and a DC group delay of exactly τ = 14 samples
  (Σ n·h = 14, 28 ms); keep every 10th (→ 50 Hz). A linear-phase stage 2 meeting the
  same band edges needs ≥ 45 taps (≥ 44 ms) *and* ±0.43 dB passband ripple with a 5 % DC
  error, which biases positions; this design has neither.

Overall (measured by tests/core/test_decimate.py): within ±0.05 dB to 5 Hz, ≥ 45.3 dB
attenuation of every frequency that aliases into 0–25 Hz, group delay 29.9–31.5 ms over
0–5 Hz and exactly 300 steps = 30.0 ms at DC. Output stamps are the input step stamps minus
300 steps, so a sample's ``stamp_ns`` is the source time it represents (exact for constant
and constant-velocity signals), on the 20 ms grid ``stamp_ns ≡ 0 (mod 20 ms)`` when input
stamps are on the 0.1 ms grid.

``mode="subsample"`` (default): every 200th step as is (no filter, no delay), on the same
grid. Default because it measured at least as good for identification: over 40 simulated
randomised trials (seeds 0–39, core of 2026-12-13 12:30), mean |error| of the length
estimates 0.615 mm (subsample) vs 0.654 mm (filter) on the 24 trials both identified, all
nine properties within spec in 14 vs 12 trials; an earlier run (seeds 0–35): 0.544 vs
0.611 mm, 19 vs 16 trials. The paired difference (0.04 ± 0.09 mm) is not significant; the
simulated sensors have no vibration to alias. Re-measure on real data: the filter is the
safe choice against high-frequency noise.

Both carry the switch as "pressed at any step in the sample's last 20 ms" (aligned with the
delay-corrected stamp). Filter state is carried across blocks of any size, so streaming
equals one-shot filtering of the concatenated stream. Gaps (by stamps; ``seq`` gaps are
counted too) up to ``max_fill_ms`` are bridged by holding the last values; longer gaps,
misaligned stamps and period changes reset the filter; stale or duplicate blocks and bad
blocks (missing columns, wrong lengths, non-finite values) are counted and skipped, unless
``resync_blocks`` stale blocks in a row continue one another (the source restarted its
clock): then the stream restarts on them.
``update`` never raises on bad input.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np
from scipy import signal

from propid.core.errors import ConfigError
from propid.core.stream.raw import CONTROL_PERIOD_NS, RAW_FIELDS, RawBlock
from propid.core.stream.sample import FLOAT_FIELDS, Sample

#: Raw column feeding each Sample float field (in the order of sample.FLOAT_FIELDS): the
#: remote tip's pose, velocities and the force estimate, i.e. the raw columns after the master's.
SAMPLE_SOURCES: tuple[str, ...] = RAW_FIELDS[3:]

OUTPUT_PERIOD_NS = 20_000_000  # 50 Hz
MODES = ("filter", "subsample")

# stage design: (rate Hz, factor, taps, pass edge Hz, stop edge Hz, delay in stage samples)
_STAGES = (
    (10_000.0, 20, 41, 25.0, 475.0, 20),
    (500.0, 10, 61, 5.0, 25.0, 14),
)


@dataclass(frozen=True)
class DecimatorConfig:
    """``mode``: "filter" or "subsample"; ``input_period_ns``/``output_period_ns``: the
    raw (10 kHz) and sample (50 Hz) periods (the filter is designed for 200:1 only);
    ``max_fill_ms``: longest gap bridged by holding the last values (longer → reset);
    ``switch_window_ms``: how far back a switch press counts (20 ms); ``resync_blocks``:
    this many consecutive stale blocks that continue one another mean the source restarted
    its clock (a restarted controller): the filter restarts on them (fewer are skipped)."""

    mode: str = "subsample"
    input_period_ns: int = CONTROL_PERIOD_NS
    output_period_ns: int = OUTPUT_PERIOD_NS
    max_fill_ms: float = 50.0
    switch_window_ms: float = 20.0
    resync_blocks: int = 3

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError("decimator.mode", f"one of {MODES}", self.mode)
        if self.input_period_ns <= 0 or self.output_period_ns % self.input_period_ns:
            raise ConfigError(
                "decimator.output_period_ns",
                "a positive multiple of input_period_ns",
                (self.input_period_ns, self.output_period_ns),
            )
        if self.mode == "filter" and self.factor != math.prod(s[1] for s in _STAGES):
            raise ConfigError(
                "decimator.output_period_ns",
                "200 × input_period_ns in filter mode (10 kHz → 50 Hz)",
                self.output_period_ns,
            )
        if not (isinstance(self.resync_blocks, int) and self.resync_blocks >= 1):
            raise ConfigError("decimator.resync_blocks", "an integer >= 1", self.resync_blocks)
        for name in ("max_fill_ms", "switch_window_ms"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"decimator.{name}", "a finite number >= 0 (ms)", v)

    @property
    def factor(self) -> int:
        return self.output_period_ns // self.input_period_ns


def _lowdelay_fir(
    taps: int, tau: int, fs: float, fp: float, fst: float, iters: int = 40
) -> np.ndarray:
    """Real FIR with H(f) ≈ exp(−j2πfτ/fs) on [0, fp], ≈ 0 on [fst, fs/2]; Σh = 1 and
    Σ n·h = τ exactly (equality-constrained weighted least squares, Lawson reweighting)."""
    fpb = np.linspace(0.0, fp, 60)
    fsb = np.linspace(fst, fs / 2, 500)
    f = np.concatenate([fpb, fsb])
    n = np.arange(taps, dtype=np.float64)
    ph = 2 * np.pi * np.outer(f, n) / fs
    a = np.vstack([np.cos(ph), -np.sin(ph)])
    want = np.concatenate([np.exp(-2j * np.pi * fpb * tau / fs), np.zeros(len(fsb))])
    d = np.concatenate([want.real, want.imag])
    cons = np.vstack([np.ones(taps), n])
    rhs_c = np.array([1.0, float(tau)])
    w = np.ones(len(f))
    h = np.zeros(taps)
    for _ in range(iters):
        sw = np.sqrt(np.concatenate([w, w]))
        aw, dw = a * sw[:, None], d * sw
        kkt = np.block([[aw.T @ aw, cons.T], [cons, np.zeros((2, 2))]])
        h = np.linalg.solve(kkt, np.concatenate([aw.T @ dw, rhs_c]))[:taps]
        e = a @ h - d
        w = w * (np.hypot(e[: len(f)], e[len(f) :]) + 1e-15)
        w /= w.mean()
    return h


@cache
def _stage_taps(index: int) -> np.ndarray:
    fs, _, taps, fp, fst, tau = _STAGES[index]
    if index == 0:
        h = signal.remez(taps, [0.0, fp, fst, fs / 2], [1.0, 0.0], fs=fs)
        h = h / np.sum(h)
    else:
        h = _lowdelay_fir(taps, tau, fs, fp, fst)
    h.setflags(write=False)
    return h


def filter_taps() -> tuple[np.ndarray, np.ndarray]:
    """The (stage-1, stage-2) FIR taps (read-only arrays)."""
    return _stage_taps(0), _stage_taps(1)


def filter_delay_steps() -> int:
    """DC group delay of the cascade in input steps (300 = 30 ms at 10 kHz)."""
    d = 0
    mult = 1
    for _, factor, _, _, _, tau in _STAGES:
        d += mult * tau
        mult *= factor
    return d


def _warmup_steps() -> int:
    """Steps after a start before an output depends on real input only (940 = 94 ms)."""
    span, mult = 0, 1
    for _, factor, taps, *_ in _STAGES:
        span += mult * (taps - 1)
        mult *= factor
    return span - filter_delay_steps()


def design_response(freqs_hz: np.ndarray) -> np.ndarray:
    """Theoretical overall complex gain H1(f)·H2(f folded to ±250 Hz) at input frequencies
    (before the final decimation; multiply by exp(j2πf·30 ms) to remove the delay)."""
    h1, h2 = filter_taps()
    f = np.asarray(freqs_hz, dtype=np.float64)
    _, g1 = signal.freqz(h1, worN=f, fs=_STAGES[0][0])
    fold = (f + 250.0) % 500.0 - 250.0
    _, g2 = signal.freqz(h2, worN=np.abs(fold), fs=_STAGES[1][0])
    g2 = np.where(fold < 0, np.conj(g2), g2)
    return g1 * g2


class Decimator:
    """``Decimator(config).update(block) -> list[Sample]``; ``reset()``; ``counts``."""

    def __init__(self, config: DecimatorConfig | None = None) -> None:
        self.config = config or DecimatorConfig()
        c = self.config
        self._filter = c.mode == "filter"
        self.delay_steps = filter_delay_steps() if self._filter else 0
        self.delay_ns = self.delay_steps * c.input_period_ns
        #: outputs earlier than this after a (re)start still depend on the held first value
        self.warmup_ns = (_warmup_steps() if self._filter else 0) * c.input_period_ns
        self._window = max(1, round(c.switch_window_ms * 1e6 / c.input_period_ns))
        self._max_fill = int(c.max_fill_ms * 1e6 // c.input_period_ns)
        self._src = [RAW_FIELDS.index(k) for k in SAMPLE_SOURCES]
        self.counts: dict[str, int] = dict.fromkeys(
            (
                "blocks",
                "steps",
                "samples",
                "bad_blocks",
                "seq_gaps",
                "missing_blocks",
                "filled_steps",
                "resets",
                "out_of_order",
                "restarts",
            ),
            0,
        )
        #: bad-input kind → count (e.g. "nonfinite", "length", "stale"); last reason text.
        self.errors: dict[str, int] = {}
        self.last_error = ""
        self._last_seq: int | None = None
        self._rival_next: int | None = None
        self._rival_run = 0
        self.reset()

    # ------------------------------------------------------------------ state

    def reset(self) -> None:
        """Forget the stream: the next block starts afresh (counters are kept)."""
        self._started = False
        self._t0 = 0  # stamp of input step 0
        self._i = 0  # input steps consumed since reset
        self._phase = 0  # input steps i ≡ phase (mod factor) produce outputs
        self._next_stamp = 0
        self._zi: list[np.ndarray] = []
        self._last = np.zeros(len(SAMPLE_SOURCES))
        self._sw = np.zeros(0, dtype=np.bool_)  # switch history ending at step _i - 1

    def _start(self, stamp_ns: int, first: np.ndarray) -> None:
        c = self.config
        self._started = True
        self._t0 = stamp_ns
        self._i = 0
        self._next_stamp = stamp_ns
        offset = (self.delay_ns - stamp_ns) % c.output_period_ns
        self._phase = -(-offset // c.input_period_ns) % c.factor
        self._zi = []
        level = first.astype(np.float64)
        if self._filter:
            for k in range(len(_STAGES)):
                h = _stage_taps(k)
                self._zi.append(signal.lfilter_zi(h, 1.0)[:, None] * level[None, :])
                level = level * float(np.sum(h))

    # ------------------------------------------------------------------ input checks

    def _bad(self, kind: str, reason: str) -> list[Sample]:
        self.counts["bad_blocks"] += 1
        self.errors[kind] = self.errors.get(kind, 0) + 1
        self.last_error = reason
        return []

    def _columns(self, block: Any) -> tuple[np.ndarray, np.ndarray] | str:
        """(values (n, 9), switch (n,)) or the reason the block is unusable."""
        if not isinstance(block, RawBlock):
            return f"type:not a RawBlock ({type(block).__name__})"
        try:
            n = block.n
            cols = [np.asarray(block.columns[k], dtype=np.float64) for k in SAMPLE_SOURCES]
            sw = np.asarray(block.switch, dtype=np.bool_)
            stamp, period = int(block.stamp_ns), int(block.period_ns)
            int(block.seq)
        except KeyError as e:
            return f"column:missing column {e}"
        except (TypeError, ValueError, AttributeError) as e:
            return f"type:unreadable block ({e})"
        if n < 1 or any(col.shape != (n,) for col in cols) or sw.shape != (n,):
            return f"length:columns do not all have n = {n} values"
        values = np.stack(cols, axis=1)
        if not np.isfinite(values).all():
            return "nonfinite:non-finite value in the block"
        if period != self.config.input_period_ns:
            return f"period:period_ns {period}, expected {self.config.input_period_ns}"
        if stamp < 0:
            return f"stamp:negative stamp_ns {stamp}"
        return values, sw

    # ------------------------------------------------------------------ update

    def update(self, block: RawBlock) -> list[Sample]:
        """Consume one raw block; the 50 Hz samples completed by it (possibly none)."""
        got = self._columns(block)
        if isinstance(got, str):
            kind, _, reason = got.partition(":")
            return self._bad(kind, reason)
        values, sw = got
        self._count_seq(int(block.seq))
        stamp = int(block.stamp_ns)
        period = self.config.input_period_ns
        out: list[Sample] = []
        if self._started:
            delta = stamp - self._next_stamp
            if delta < 0:
                if not self._rival(stamp, len(sw)):
                    self.counts["out_of_order"] += 1
                    self.errors["stale"] = self.errors.get("stale", 0) + 1
                    self.last_error = f"stale block: stamp_ns {stamp} < expected {self._next_stamp}"
                    return []
                self.counts["restarts"] += 1
                self.reset()
        self._rival_next, self._rival_run = None, 0
        if self._started:
            delta = stamp - self._next_stamp
            if delta % period or delta // period > self._max_fill:
                self.counts["resets"] += 1
                self.reset()
            elif delta:
                missing = delta // period
                self.counts["filled_steps"] += missing
                hold = np.repeat(self._last[None, :], missing, axis=0)
                out += self._process(hold, np.zeros(missing, dtype=np.bool_))
        if not self._started:
            self._start(stamp, values[0])
        self.counts["blocks"] += 1
        self.counts["steps"] += len(sw)
        out += self._process(values, sw)
        return out

    def _rival(self, stamp: int, n: int) -> bool:
        """Track stale blocks that continue one another: a source that restarted its clock
        (e.g. a restarted controller). True once ``resync_blocks`` of them in a row came."""
        run = self._rival_run + 1 if self._rival_next == stamp else 1
        self._rival_next = stamp + n * self.config.input_period_ns
        self._rival_run = run
        return run >= self.config.resync_blocks

    def _count_seq(self, seq: int) -> None:
        last = self._last_seq
        if last is not None and seq != last + 1:
            self.counts["seq_gaps"] += 1
            if seq > last + 1:
                self.counts["missing_blocks"] += seq - last - 1
        if last is None or seq > last:
            self._last_seq = seq

    def _process(self, values: np.ndarray, sw: np.ndarray) -> list[Sample]:
        c = self.config
        n = len(sw)
        i0 = self._i
        if self._filter:
            # stage 1 runs at every step and keeps steps i ≡ phase (mod 20); stage 2 runs on
            # those and keeps i ≡ phase (mod 200): the polyphase cascade, state in _zi
            h1, h2 = filter_taps()
            f1 = _STAGES[0][1]
            y1, self._zi[0] = signal.lfilter(h1, 1.0, values, axis=0, zi=self._zi[0])
            k1 = np.arange(i0 + (self._phase - i0) % f1, i0 + n, f1)
            if len(k1):
                y2, self._zi[1] = signal.lfilter(h2, 1.0, y1[k1 - i0], axis=0, zi=self._zi[1])
                keep = np.flatnonzero((k1 - self._phase) % c.factor == 0)
                idx, rows = k1[keep], y2[keep]
            else:
                idx, rows = k1, y1[:0]
        else:
            idx = np.arange(i0 + (self._phase - i0) % c.factor, i0 + n, c.factor)
            rows = values[idx - i0]
        self._last = values[-1].copy()
        # switch: pressed at any step in (t - window, t], t the output's (delayed) step
        hist = np.concatenate([self._sw, sw])
        base = i0 - len(self._sw)
        csum = np.concatenate([[0], np.cumsum(hist, dtype=np.int64)])
        self._i += n
        keep_hist = self.delay_steps + self._window
        self._sw = hist[-keep_hist:] if len(hist) > keep_hist else hist
        self._next_stamp += n * c.input_period_ns
        out: list[Sample] = []
        for i, row in zip(idx.tolist(), rows, strict=True):
            t_step = i - self.delay_steps
            if t_step < 0:
                continue  # before the stream began (filter warm-up from the held start)
            hi = t_step - base + 1
            lo = max(0, hi - self._window)
            pressed = csum[max(hi, 0)] - csum[lo] > 0
            stamp = self._t0 + t_step * c.input_period_ns
            fields = dict(zip(FLOAT_FIELDS, row.tolist(), strict=True))
            out.append(Sample(stamp, **fields, switch=bool(pressed)))
        self.counts["samples"] += len(out)
        return out

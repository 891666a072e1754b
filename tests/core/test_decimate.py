"""core/decimate.py: frequency response targets, streaming == one-shot, exact stamps, gaps."""

from __future__ import annotations

import numpy as np
import pytest

from propid.core.errors import ConfigError
from propid.core.stream.decimate import (
    SAMPLE_SOURCES,
    Decimator,
    DecimatorConfig,
    design_response,
    filter_delay_steps,
    filter_taps,
)
from propid.core.stream.raw import RAW_FIELDS, RawBlock
from propid.core.stream.sample import FLOAT_FIELDS, Sample

FILTER = DecimatorConfig(mode="filter")
P = 100_000  # input period, ns
OUT = 20_000_000  # output period, ns


def _blocks(
    cols: dict[str, np.ndarray],
    switch: np.ndarray | None = None,
    t0: int = 0,
    sizes: list[int] | None = None,
) -> list[RawBlock]:
    n = len(next(iter(cols.values())))
    full = {k: cols.get(k, np.zeros(n)) for k in RAW_FIELDS}
    sw = np.zeros(n, dtype=bool) if switch is None else switch
    sizes = sizes or [100] * (n // 100) + ([n % 100] if n % 100 else [])
    out, i = [], 0
    for seq, m in enumerate(sizes):
        sl = slice(i, i + m)
        out.append(RawBlock(t0 + i * P, seq, {k: v[sl].copy() for k, v in full.items()}, sw[sl]))
        i += m
    assert i == n
    return out


def _run(dec: Decimator, blocks: list[RawBlock]) -> list[Sample]:
    out: list[Sample] = []
    for b in blocks:
        out += dec.update(b)
    return out


def _random_sizes(rng: np.random.Generator, n: int) -> list[int]:
    sizes = []
    while sum(sizes) < n:
        sizes.append(int(min(rng.integers(1, 450), n - sum(sizes))))
    return sizes


# ---------------------------------------------------------------------------- response

PASS_HZ = [0.1, 0.5, 1.0, 2.0, 3.0, 4.0, 5.0]
STOP_HZ = [25.0, 26.0, 30.0, 40.0, 49.5, 50.0, 60.0, 75.0, 100.0, 150.0, 200.0, 249.0]
STOP_HZ += [250.0, 251.0, 300.0, 400.0, 450.0, 475.0, 490.0, 500.0, 510.0, 525.0, 975.0]
STOP_HZ += [1000.0, 1025.0, 2500.0, 4975.0, 4999.0]


def _measured_gain(f: float, rng: np.random.Generator) -> tuple[float, float]:
    """Feed cos/sin at ``f`` on x/y; |z| and phase of z·exp(−j2πft) of the output samples,
    z = x + j y, after the filter has settled (t ≥ 0.2 s)."""
    n = 6_000
    t = np.arange(n) * P * 1e-9
    cols = {"remote_x": np.cos(2 * np.pi * f * t), "remote_y": np.sin(2 * np.pi * f * t)}
    out = _run(Decimator(FILTER), _blocks(cols, sizes=_random_sizes(rng, n)))
    ts = np.array([s.stamp_ns for s in out]) * 1e-9
    z = np.array([s.x + 1j * s.y for s in out])[ts >= 0.2]
    rot = z * np.exp(-2j * np.pi * f * ts[ts >= 0.2])
    gain = np.abs(z)
    assert np.ptp(gain) < 1e-6 * max(1.0, gain.mean()) + 1e-9  # a single tone in steady state
    return float(gain.mean()), float(np.angle(rot.mean()))


def test_frequency_response_meets_targets() -> None:
    rng = np.random.default_rng(1)
    worst_pass, worst_stop, worst_delay_ms = 0.0, -1e9, 0.0
    for f in PASS_HZ:
        g, phase = _measured_gain(f, rng)
        db = 20 * np.log10(g)
        assert abs(db) <= 0.5, f"{f} Hz: {db:.3f} dB"
        assert g == pytest.approx(abs(design_response(np.array([f]))[0]), rel=1e-6)
        # the residual phase after the 30 ms stamp correction, as a delay error
        delay_err_ms = -phase / (2 * np.pi * f) * 1e3
        worst_pass = max(worst_pass, abs(db))
        worst_delay_ms = max(worst_delay_ms, abs(delay_err_ms))
    for f in STOP_HZ:
        g, _ = _measured_gain(f, rng)
        db = 20 * np.log10(max(g, 1e-300))
        assert db <= -40.0, f"{f} Hz: only {-db:.1f} dB attenuation"
        worst_stop = max(worst_stop, db)
    # group delay (30 ms stamp correction + residual) stays well under 50 ms
    assert filter_delay_steps() * P * 1e-6 + worst_delay_ms <= 50.0
    assert worst_pass <= 0.05 and worst_stop <= -45.0 and worst_delay_ms <= 1.6


def test_design_figures() -> None:
    h1, h2 = filter_taps()
    assert len(h1) == 41 and len(h2) == 61
    assert np.sum(h1) == pytest.approx(1.0, abs=1e-14)
    assert np.sum(h2) == pytest.approx(1.0, abs=1e-12)
    assert np.arange(61) @ h2 == pytest.approx(14.0, abs=1e-10)  # DC delay 28 ms
    assert filter_delay_steps() == 300
    f = np.linspace(0.0, 5.0, 501)
    assert np.max(np.abs(20 * np.log10(np.abs(design_response(f))))) < 0.05


# ---------------------------------------------------------------------------- streaming


def _reference(values: np.ndarray) -> np.ndarray:
    """Independent one-shot cascade: direct convolutions, input held at its first value
    before the start, rows at every input step (before picking)."""
    h1, h2 = filter_taps()
    pad1 = np.vstack([np.repeat(values[:1], len(h1) - 1, axis=0), values])
    y1 = np.stack(
        [np.convolve(pad1[:, c], h1, mode="valid") for c in range(values.shape[1])], axis=1
    )
    return y1, h2


def test_streaming_equals_one_shot_and_reference() -> None:
    rng = np.random.default_rng(7)
    n = 20_000
    cols = {k: np.cumsum(rng.normal(size=n)) * 1e-4 + rng.normal() for k in SAMPLE_SOURCES}
    one = _run(Decimator(FILTER), _blocks(cols, sizes=[n]))
    streamed = _run(Decimator(FILTER), _blocks(cols, sizes=_random_sizes(rng, n)))
    assert [s.stamp_ns for s in one] == [s.stamp_ns for s in streamed]
    a = np.array([[getattr(s, k) for k in FLOAT_FIELDS] for s in one])
    b = np.array([[getattr(s, k) for k in FLOAT_FIELDS] for s in streamed])
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)
    # independent reference: convolve stage 1, keep every 20th, convolve stage 2, every 10th
    values = np.stack([cols[k] for k in SAMPLE_SOURCES], axis=1)
    y1, h2 = _reference(values)
    z = y1[0::20]  # steps 0, 20, ... (phase 300 % 20 == 0)
    z = np.vstack([np.repeat(z[:1], len(h2) - 1, axis=0), z])
    y2 = np.stack([np.convolve(z[:, c], h2, mode="valid") for c in range(9)], axis=1)
    ref = y2[15::10]  # steps 300, 500, ... → stamps 0, 20 ms, ...
    np.testing.assert_allclose(a, ref[: len(a)], rtol=0, atol=1e-12)
    assert len(a) == (n - 1 - 300) // 200 + 1


# ---------------------------------------------------------------------------- stamps


@pytest.mark.parametrize("t0", [0, 1_234_500_000, 7 * P, 12_345])
@pytest.mark.parametrize("mode", ["filter", "subsample"])
def test_stamps_exact(t0: int, mode: str) -> None:
    n = 5_000
    dec = Decimator(DecimatorConfig(mode=mode))
    ramp = 0.1 + 0.02 * np.arange(n) * P * 1e-9
    out = _run(dec, _blocks({"remote_x": ramp, "fy": np.full(n, -1.5)}, t0=t0))
    stamps = np.array([s.stamp_ns for s in out])
    assert np.all(np.diff(stamps) == OUT)
    assert stamps[0] >= t0 and stamps[0] - t0 < OUT
    if t0 % P == 0:
        assert np.all(stamps % OUT == 0)
    # delay-corrected: a ramp (and a constant) come out at the value of their stamp
    settled = stamps - t0 >= dec.warmup_ns
    assert dec.warmup_ns == (940 * P if mode == "filter" else 0)
    x = np.array([s.x for s in out])[settled]
    want = 0.1 + 0.02 * (stamps[settled] - t0) * 1e-9
    np.testing.assert_allclose(x, want, rtol=0, atol=1e-13)
    assert all(s.fy == pytest.approx(-1.5, abs=1e-13) for s in out)
    assert dec.delay_ns == (300 * P if mode == "filter" else 0)


def test_subsample_picks_the_step_at_the_stamp() -> None:
    n = 3_000
    rng = np.random.default_rng(3)
    v = rng.normal(size=n)
    out = _run(Decimator(DecimatorConfig(mode="subsample")), _blocks({"torque": v}, t0=0))
    assert [s.torque for s in out] == [v[s.stamp_ns // P] for s in out]


@pytest.mark.parametrize("mode", ["filter", "subsample"])
def test_switch_pressed_in_last_20_ms(mode: str) -> None:
    n = 6_000
    for press in (2_000, 2_199, 2_200, 2_201, 3_333):
        sw = np.zeros(n, dtype=bool)
        sw[press] = True
        out = _run(Decimator(DecimatorConfig(mode=mode)), _blocks({"fx": np.zeros(n)}, switch=sw))
        on = [s.stamp_ns for s in out if s.switch]
        t = press * P
        assert on == [s.stamp_ns for s in out if s.stamp_ns - OUT < t <= s.stamp_ns]
        assert len(on) == 1


# ---------------------------------------------------------------------------- gaps, bad input


def _signal(n: int) -> dict[str, np.ndarray]:
    t = np.arange(n) * P * 1e-9
    return {"remote_x": np.sin(2 * np.pi * 1.0 * t), "remote_y": 0.05 * t}


def test_short_gap_is_filled_and_counted() -> None:
    blocks = _blocks(_signal(4_000))
    dec = Decimator(FILTER)
    out = _run(dec, blocks[:10] + blocks[11:])  # one 10 ms block lost
    assert dec.counts["seq_gaps"] == 1 and dec.counts["missing_blocks"] == 1
    assert dec.counts["filled_steps"] == 100 and dec.counts["resets"] == 0
    stamps = [s.stamp_ns for s in out]
    assert np.all(np.diff(stamps) == OUT)  # the grid goes on
    # equal to feeding the held values explicitly
    held = blocks[10]
    last = {k: np.full(100, blocks[9].columns[k][-1]) for k in RAW_FIELDS}
    filled = RawBlock(held.stamp_ns, held.seq, last, np.zeros(100, dtype=bool))
    ref = _run(Decimator(FILTER), blocks[:10] + [filled] + blocks[11:])
    assert out == ref


def test_long_gap_resets() -> None:
    blocks = _blocks(_signal(6_000))
    dec = Decimator(FILTER)
    out = _run(dec, blocks[:20] + blocks[30:])  # 100 ms lost > 50 ms
    assert dec.counts["resets"] == 1 and dec.counts["missing_blocks"] == 10
    after = [s for s in out if s.stamp_ns >= blocks[30].stamp_ns]
    fresh = _run(
        Decimator(FILTER), [RawBlock(b.stamp_ns, b.seq, b.columns, b.switch) for b in blocks[30:]]
    )
    assert after == fresh


def test_stale_and_bad_blocks_are_counted_and_skipped() -> None:
    blocks = _blocks(_signal(3_000))
    ref = _run(Decimator(FILTER), blocks)
    nan = RawBlock(0, 99, {k: np.full(100, np.nan) for k in RAW_FIELDS}, np.zeros(100, bool))
    short = RawBlock(0, 99, {k: np.zeros(5) for k in RAW_FIELDS}, np.zeros(100, bool))
    missing = RawBlock(0, 99, {"fx": np.zeros(100)}, np.zeros(100, bool))
    odd_period = RawBlock(0, 99, blocks[0].columns, blocks[0].switch, period_ns=1000)
    bad = [nan, short, missing, odd_period, "not a block", None]
    dec = Decimator(FILTER)
    out: list[Sample] = []
    for i, b in enumerate(blocks):
        out += dec.update(b)
        if i == 5:
            for x in bad:
                assert dec.update(x) == []  # type: ignore[arg-type]
            assert dec.update(blocks[3]) == []  # stale duplicate
    assert out == ref
    assert dec.counts["bad_blocks"] == len(bad) and dec.counts["out_of_order"] == 1
    assert dec.errors == {
        "nonfinite": 1,
        "length": 1,
        "column": 1,
        "period": 1,
        "type": 2,
        "stale": 1,
    }
    assert dec.last_error


def test_block_of_one_step_and_reset() -> None:
    blocks = _blocks(_signal(2_500), sizes=[1] * 2_500)
    dec = Decimator(FILTER)
    a = _run(dec, blocks)
    dec.reset()
    b = _run(dec, blocks)
    assert a == b and len(a) == (2_500 - 1 - 300) // 200 + 1


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [
        ({"mode": "average"}, "decimator.mode"),
        ({"mode": "filter", "output_period_ns": 10_000_000}, "decimator.output_period_ns"),
        ({"output_period_ns": 20_000_001}, "decimator.output_period_ns"),
        ({"max_fill_ms": -1.0}, "decimator.max_fill_ms"),
    ],
)
def test_config_errors(kwargs: dict, key: str) -> None:
    with pytest.raises(ConfigError) as e:
        DecimatorConfig(**kwargs)
    assert e.value.key == key


def test_subsample_allows_other_ratios() -> None:
    dec = Decimator(DecimatorConfig(mode="subsample", output_period_ns=10_000_000))
    out = _run(dec, _blocks(_signal(1_000)))
    assert np.all(np.diff([s.stamp_ns for s in out]) == 10_000_000)


def test_source_restarting_its_clock_resyncs_but_single_stale_blocks_do_not() -> None:
    first = _blocks(_signal(3_000), t0=50 * OUT)
    again = _blocks(_signal(3_000), t0=0)  # e.g. a restarted controller
    dec = Decimator(FILTER)
    _run(dec, first)
    assert dec.update(again[0]) == [] and dec.update(again[1]) == []
    out = _run(dec, again[2:])
    assert dec.counts["restarts"] == 1 and dec.counts["out_of_order"] == 2
    assert out == _run(Decimator(FILTER), again[2:])
    # isolated stale blocks (not continuing one another) never restart the stream
    dec = Decimator(FILTER)
    _run(dec, first)
    for b in (again[0], again[5], again[1], again[9]):
        assert dec.update(b) == []
    assert dec.counts["restarts"] == 0 and dec.counts["out_of_order"] == 4


def test_default_mode_is_subsample() -> None:
    # measured on simulated trials (see core/decimate.py): subsampling gave estimates at
    # least as good as the anti-alias filter, so it is the default
    assert DecimatorConfig().mode == "subsample" and Decimator().delay_ns == 0

"""Replay: timing through an injected clock, filters, retargeting, the offline sample path,
and republication over Zenoh."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from propid.core.errors import ConfigError
from propid.core.model.properties import Geometry
from propid.core.stream import messages as codec
from propid.core.stream.decimate import Decimator
from propid.core.stream.raw import RAW_FIELDS, RawBlock, TruthBlock
from propid.core.stream.sample import Sample
from propid.services.archive import ArchivedMessage, count_messages
from propid.services.config import CommonConfig
from propid.services.recorder import ArchiveWriter, topic_filter
from propid.services.replay import (
    Config,
    replay,
    retarget,
    run,
    samples_from_archive,
    truth_from_archive,
)

T0 = 1_765_600_000 * 10**9
MS = 10**6


class FakeClock:
    """Time moves only when the replay sleeps."""

    def __init__(self, t: float = 100.0) -> None:
        self.t = t
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.sleeps.append(dt)
        self.t += dt


def _msgs(times_ms: list[int], topic: str = "propid/a/teleop/sample") -> list[ArchivedMessage]:
    return [ArchivedMessage(topic, T0 + t * MS, 0, b"%d" % i, "") for i, t in enumerate(times_ms)]


def test_original_timing_divided_by_speed() -> None:
    clock, out = FakeClock(), []
    stats = replay(
        _msgs([0, 100, 100, 500]),
        lambda k, d: out.append((clock.t, k, d)),
        speed=2.0,
        clock=clock,
        sleep=clock.sleep,
    )
    assert [t for t, _, _ in out] == pytest.approx([100.0, 100.05, 100.05, 100.25])
    assert clock.sleeps == pytest.approx([0.05, 0.2])
    assert [d for _, _, d in out] == [b"0", b"1", b"2", b"3"]
    assert (stats.published, stats.span_s) == (4, 0.5)
    assert stats.wall_s == pytest.approx(0.25) and stats.speedup == pytest.approx(2.0)


def test_a_slow_publisher_is_not_made_up_for_by_sleeping_less_than_zero() -> None:
    clock = FakeClock()

    def slow_publish(k: str, d: bytes) -> None:
        clock.t += 0.3  # each publish takes 0.3 s of "wall" time

    replay(_msgs([0, 100, 200, 1000]), slow_publish, speed=1.0, clock=clock, sleep=clock.sleep)
    # due at 0, 0.1, 0.2, 1.0; ready at 0, 0.3, 0.6, 0.9 → only the last one waits (0.1 s)
    assert clock.sleeps == pytest.approx([0.1])


def test_max_speed_never_sleeps() -> None:
    clock, out = FakeClock(), []
    stats = replay(
        _msgs([0, 1000, 5000]),
        lambda k, d: out.append(d),
        speed="max",
        clock=clock,
        sleep=clock.sleep,
    )
    assert clock.sleeps == [] and len(out) == 3 and stats.speedup == float("inf")


def test_filters_retarget_errors_and_stop() -> None:
    msgs = (
        _msgs([0], "propid/a/teleop/raw")
        + _msgs([1], "propid/a/health/recorder")
        + _msgs([2], "propid/a/ident/state")
    )
    out: list[str] = []
    keep = topic_filter(["**"], ["health/*"])
    stats = replay(msgs, lambda k, d: out.append(k), speed="max", rig="b", keep=keep)
    assert out == ["propid/b/teleop/raw", "propid/b/ident/state"] and stats.skipped == 1

    def failing(k: str, d: bytes) -> None:
        if k.endswith("raw"):
            raise RuntimeError("boom")

    stats = replay(msgs, failing, speed="max")
    assert (stats.published, stats.errors) == (2, 1)
    stop = threading.Event()
    stop.set()
    assert replay(msgs, failing, speed="max", stop=stop).stopped
    assert retarget("propid/a/x/y", "") == "propid/a/x/y"
    assert retarget("other/a/x", "b") == "other/a/x"


def test_config_checks() -> None:
    Config(speed="max")
    for kw, k in [
        ({"speed": 0.0}, "replay.speed"),
        ({"speed": "fast"}, "replay.speed"),
        ({"rig": "a/b"}, "replay.rig"),
        ({"loop": 0}, "replay.loop"),
        ({"exclude": [""]}, "replay.exclude"),
    ]:
        with pytest.raises(ConfigError) as e:
            Config(**kw)
        assert e.value.key == k


# ---------------------------------------------------------------------------- offline


def _raw_block(k: int, n: int = 100) -> RawBlock:
    rng = np.random.default_rng(k)
    cols = {f: rng.normal(size=n) * 0.01 for f in RAW_FIELDS}
    return RawBlock(T0 + k * n * 100_000, k, cols, rng.random(n) > 0.7)


def test_samples_from_recorded_samples_and_from_raw_blocks(tmp_path: Path) -> None:
    samples = [
        Sample(T0 + i * 20 * MS, 0.01 * i, 0.02, 0.001 * i, switch=i % 7 == 0) for i in range(50)
    ]
    blocks = [_raw_block(k) for k in range(60)]
    geometry = Geometry()
    w = ArchiveWriter(tmp_path, "a", start_ns=T0)
    for i, s in enumerate(samples):
        w.write("propid/a/teleop/sample", codec.encode_sample(s, i), T0 + i * 20 * MS)
    w.write("propid/a/teleop/sample", b'{"seq": 99, "x": NaN}', T0 + 999 * 20 * MS)
    w.write("propid/zz/teleop/sample", codec.encode_sample(samples[0], 0), T0 + 1000 * 20 * MS)
    for k, b in enumerate(blocks):
        w.write("propid/a/teleop/raw", codec.encode_raw_block(b), T0 + k * 10 * MS)
        truth = TruthBlock(b.stamp_ns, k, np.ones(100, dtype=np.int64), np.zeros(100, np.int64))
        truth.geometry = geometry
        w.write("propid/a/sim/truth", codec.encode_truth_block(truth), T0 + k * 10 * MS)
    w.close()
    errors: list[str] = []
    ticks: list[int] = []
    got = list(
        samples_from_archive([tmp_path], "sample", rig="a", errors=errors, progress=ticks.append)
    )
    assert got == samples
    assert ticks == [count_messages([tmp_path])] == [50 + 2 + 2 * 60]
    assert len(errors) == 1 and "NaN" in errors[0]
    assert len(list(samples_from_archive([tmp_path], "sample"))) == 51  # every rig
    ref = Decimator()
    expected = [s for b in blocks for s in ref.update(b)]
    raw = list(samples_from_archive([tmp_path], "raw"))
    assert len(raw) == len(expected) > 0 and raw == expected
    assert truth_from_archive([tmp_path]) == geometry
    assert truth_from_archive([tmp_path], rig="zz") is None
    with pytest.raises(ConfigError):
        list(samples_from_archive([tmp_path], "bogus"))  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- over Zenoh


def test_replay_over_zenoh_under_another_rig(
    tmp_path: Path, common_config: CommonConfig, zenoh_session_factory, collect
) -> None:
    rig, ep = common_config.rig, f"tcp/127.0.0.1:{common_config.port}"
    sub_session = zenoh_session_factory(CommonConfig(rig=rig, listen=[ep]))
    pub_session = zenoh_session_factory(CommonConfig(rig=rig, connect=[ep]))
    w = ArchiveWriter(tmp_path, "old", start_ns=T0)
    sent = []
    for i in range(300):
        t = ["teleop/raw", "teleop/sample", "health/x"][i % 3]
        data = b'{"seq": %d}' % i
        w.write(f"propid/old/{t}", data, T0 + i * 10 * MS)  # 3 s of log time
        if not t.startswith("health"):
            sent.append((f"propid/{rig}/{t}", data))
    w.close()
    got = collect(sub_session, f"propid/{rig}/**")
    cfg = Config(common=common_config, files=[str(tmp_path)], speed="max", rig=rig)
    stats = run(cfg, pub_session)
    assert (stats.published, stats.skipped, stats.errors) == (200, 100, 0)
    items = got.wait(200, timeout=20)
    assert sorted(items) == sorted(sent)
    for topic in ("teleop/raw", "teleop/sample"):  # per key, in the recorded order
        assert [d for k, d in items if k.endswith(topic)] == [
            d for k, d in sent if k.endswith(topic)
        ]


def test_main_prints_stats_and_fails_on_a_missing_archive(
    tmp_path: Path, common_config: CommonConfig, zenoh_session_factory, capsys
) -> None:
    import json

    from propid.services.replay import main

    s = zenoh_session_factory(CommonConfig(rig=common_config.rig, listen=[]))
    w = ArchiveWriter(tmp_path, "old", start_ns=T0)
    for i in range(5):
        w.write("propid/old/teleop/sample", b'{"seq": %d}' % i, T0 + i * MS)
    w.close()
    cfg = Config(common=common_config, files=[str(tmp_path)], speed=1000.0, wait_match_s=0.0)
    assert main(cfg, s) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["replay"]
    assert (out["published"], out["skipped"], out["errors"]) == (5, 0, 0)
    assert main(Config(common=common_config, files=[str(tmp_path / "none")]), s) == 2

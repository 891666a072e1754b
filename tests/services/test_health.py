"""services/health.py: liveliness token lifetime and schema-valid health reports."""

from __future__ import annotations

import threading
from collections.abc import Callable

import jsonschema
import zenoh

from propid.schemas import load_schema
from propid.services.health import (
    Health,
    Snapshot,
    alive_key,
    collect_health,
    health_key,
    list_alive,
)
from propid.services.runtime import BadInput, Inbox, LoopStats


def test_token_and_reports(
    zenoh_session_factory: Callable[..., zenoh.Session],
    rig: str,
    collect,
    wait_alive,
    wait_until,
) -> None:
    watcher = zenoh_session_factory()
    reports = collect(watcher, health_key(rig, "unit"))
    gone = threading.Event()

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            gone.set()

    sub = watcher.liveliness().declare_subscriber(alive_key(rig, "unit"), on_token)
    calls = []

    def snap() -> Snapshot:
        calls.append(1)
        return Snapshot({"received": len(calls)}, {"loop_ms_p50": 0.5, "bad": float("nan")})

    try:
        h = Health(zenoh_session_factory(), rig, "unit", snap, period_s=0.05)
        with h:
            wait_alive(watcher, rig, "unit")
            assert list_alive(watcher, rig) == ["unit"]
            reports.wait(2, timeout=10)
            heard = collect_health(watcher, rig, wait_s=0.3)
            assert list(heard) == ["unit"] and heard["unit"].counts["received"] >= 1
        assert gone.wait(10), "token not withdrawn on stop"
        items = reports.wait(3, timeout=10)
        wait_until(lambda: any(m["status"] == "stopping" for m in reports.json()), timeout=10)
    finally:
        sub.undeclare()
    v = jsonschema.Draft202012Validator(load_schema("health"))
    msgs = [m for m in reports.json()]
    for m in msgs:
        v.validate(m)
    assert msgs[-1]["status"] == "stopping" and "bad" not in msgs[-1]["timing"]
    assert [m["seq"] for m in msgs] == list(range(len(msgs)))
    assert len(items) >= 3


def test_bad_input_logs_once_per_kind_counts_all(caplog) -> None:
    bad = BadInput()
    with caplog.at_level("WARNING"):
        for _ in range(12):
            bad.report("bad_json", "payload is not JSON")
        bad.report("nan", "non-finite")
    assert bad.snapshot() == {"bad_json": 12, "nan": 1} and bad.total == 13
    lines = [r.getMessage() for r in caplog.records]
    assert len(lines) == 3  # first bad_json, the 10th bad_json, first nan
    assert "(10 so far)" in lines[1] and bad.last_error == "nan: non-finite"


def test_inbox_drops_when_full_and_loop_stats() -> None:
    class _S:
        key_expr = "k"

        class payload:  # noqa: N801 - mimics zenoh.Sample.payload
            @staticmethod
            def to_bytes() -> bytes:
                return b"x"

    box = Inbox(maxsize=2)
    for _ in range(3):
        box(_S())
    assert box.received == 2 and box.drops == 1
    assert box.get(0).payload == b"x" and box.qsize() == 1
    stats = LoopStats(keep=4)
    assert stats.summary() == {}
    for s in (0.001, 0.002, 0.003, 0.004, 0.005):
        stats.add(s)
    summ = stats.summary("x")
    assert summ["x_ms_max"] == 5.0 and summ["x_ms_p50"] == 3.5

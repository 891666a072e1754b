"""``propid status``: liveliness + last health of every process, as a table or JSON."""

from __future__ import annotations

import json

from propid.services.health import Health, Snapshot
from propid.services.status import format_table, gather


def test_gather_and_table(common_config, zenoh_session_factory, wait_until) -> None:
    rig = common_config.rig
    a, b = zenoh_session_factory(), zenoh_session_factory()
    snap = Snapshot(counts={"received": 7, "bad_sample": 2}, timing={"sample_ms_p99": 0.5})
    snap.last_error = "bad_sample: payload is not JSON"
    with Health(a, rig, "segmenter", lambda: snap, period_s=0.1):
        status = gather(b, rig, wait_s=1.0)
        assert status["alive"] == ["segmenter"]
        h = status["health"]["segmenter"]
        assert h["counts"] == {"received": 7, "bad_sample": 2}
        assert h["status"] == "ok"
        table = format_table(status)
        assert "segmenter" in table and "received=7" in table and "bad=2" in table
        assert "sample_ms_p99=0.50" in table and "last error: bad_sample" in table
    gone = gather(b, rig, wait_s=0.3)
    assert gone["alive"] == []
    assert "nobody is alive" in format_table({"rig": rig, "alive": [], "health": {}})


def test_cli_json_and_exit_code(common_config, zsession, start_service, wait_alive) -> None:
    rig = common_config.rig
    with Health(zsession, rig, "decimator", lambda: Snapshot(counts={"published": 3}), 0.1):
        p = start_service("status", "--json", "--wait", "1.5", name="status")
        assert p.wait(30) == 0, p.output()
        line = [ln for ln in p.output().splitlines() if ln.startswith("{")][-1]
        d = json.loads(line)
        assert d["rig"] == rig and "decimator" in d["alive"]
        assert d["health"]["decimator"]["counts"]["published"] == 3
    p = start_service("status", "--rig", "nobody_here", "--wait", "0.3", name="status2")
    assert p.wait(30) == 1
    assert "nobody is alive" in p.output()

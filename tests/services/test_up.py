"""``propid up``: every process its own OS process, restarted when it dies, all stopped by
one SIGINT."""

from __future__ import annotations

import json
import os
import signal

from propid.services.health import list_alive
from propid.services.session import key
from propid.services.up import Config, commands


def test_commands() -> None:
    cmds = commands(Config(processes=["segmenter", "recorder", "controller"], trials=2), ["-x"])
    assert list(cmds) == ["recorder", "segmenter", "controller"]
    assert cmds["recorder"][-2:] == ["record", "-x"]
    assert cmds["controller"][-4:-2] == ["--trials", "2"]
    assert sorted(cmds["controller"][-2:]) == ["--wait-for=recorder", "--wait-for=segmenter"]


def test_up_restarts_a_dead_process_and_stops_all(
    common_config, zsession, start_service, wait_alive, collect, wait_until
) -> None:
    rig = common_config.rig
    health = collect(zsession, key(rig, "health/segmenter"))
    up = start_service("up", "--processes", "decimator,segmenter", name="up")
    wait_alive(zsession, rig, "decimator")
    wait_alive(zsession, rig, "segmenter")
    health.wait(1, timeout=20)
    first_pid = json.loads(health.payloads()[-1])["pid"]
    os.kill(first_pid, signal.SIGKILL)

    def restarted() -> bool:
        pids = {json.loads(p)["pid"] for p in health.payloads()}
        return len(pids) >= 2

    wait_until(restarted, timeout=30, message="segmenter not restarted")
    assert up.stop(signal.SIGINT, timeout=30) == 0, up.output()
    assert list_alive(zsession, rig) == []
    assert "restarting" in up.output()

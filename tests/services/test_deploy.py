"""deploy/: the router config is a valid Zenoh config, clients reach each other through it,
and the example service TOML loads."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import zenoh

from propid.services import config as cfg
from propid.services.config import CommonConfig
from propid.services.session import declare_publisher, key, open_session

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


def test_router_config_parses() -> None:
    c = zenoh.Config.from_file(str(DEPLOY / "zenohd.json5"))
    assert json.loads(c.get_json("mode")) == "router"
    assert json.loads(c.get_json("scouting/multicast/enabled")) is False
    assert json.loads(c.get_json("adminspace/enabled")) is False


def test_service_toml_loads_in_client_mode() -> None:
    c = cfg.load(cfg.ControllerConfig, "controller", DEPLOY / "propid.toml", env={})
    assert c.common.mode == "client" and c.common.connect == ["tcp/router.lab:7447"]
    assert c.trials == 0 and c.wait_for == ["decimator"]
    d = cfg.load(cfg.DecimatorServiceConfig, "decimator", DEPLOY / "propid.toml", env={})
    assert d.mode == "subsample"


def test_clients_meet_through_the_router_config(
    free_port: int, rig: str, collect: Callable
) -> None:
    """The router runtime of a Python session is zenohd's: run deploy/zenohd.json5 on a
    loopback port and connect two propid client-mode sessions to it."""
    conf = zenoh.Config.from_file(str(DEPLOY / "zenohd.json5"))
    endpoint = f"tcp/127.0.0.1:{free_port}"
    conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
    client = CommonConfig(rig=rig, mode="client", connect=[endpoint])
    with zenoh.open(conf), open_session(client) as a, open_session(client) as b:
        got = collect(b, key(rig, "x"))
        pub = declare_publisher(a, key(rig, "x"))
        try:
            for _ in range(500):
                pub.put(b"{}")
                if got.arrived(1, timeout=0.02):
                    break
            got.wait(1, timeout=1)
        finally:
            pub.undeclare()

"""services/session.py: settings, loopback discovery without scouting, recovery of the hub."""

from __future__ import annotations

import json
from collections.abc import Callable

import pytest
import zenoh

from propid.services.config import CommonConfig
from propid.services.session import (
    RAW,
    Answerer,
    QueryError,
    declare_publisher,
    key,
    prefix,
    query,
    suffix_of,
    zenoh_config,
    zenoh_settings,
)


def test_keys() -> None:
    assert key("rig1", RAW) == "propid/rig1/teleop/raw"
    assert key("rig1", "/health/decimator/") == "propid/rig1/health/decimator"
    assert prefix("r") == "propid/r"
    assert suffix_of("rig1", "propid/rig1/teleop/raw") == RAW
    assert suffix_of("rig1", "other/x") == "other/x"


def test_embedded_default_settings() -> None:
    s = zenoh_settings(CommonConfig(port=7999))
    assert s["mode"] == "peer"
    assert s["scouting/multicast/enabled"] is False
    assert s["listen/endpoints"] == ["tcp/127.0.0.1:7999", "tcp/127.0.0.1:0"]
    assert s["listen/exit_on_failure"] is False
    assert s["connect/endpoints"] == ["tcp/127.0.0.1:7999"]
    assert s["connect/timeout_ms"] == -1


def test_lab_settings() -> None:
    s = zenoh_settings(CommonConfig(mode="client", connect=["tcp/10.1.1.1:7447"]))
    assert s["mode"] == "client" and s["connect/endpoints"] == ["tcp/10.1.1.1:7447"]
    assert "listen/endpoints" not in s
    p = zenoh_settings(CommonConfig(connect=["tcp/10.1.1.1:7447"], listen=["tcp/0.0.0.0:7450"]))
    assert p["listen/endpoints"] == ["tcp/0.0.0.0:7450"]
    assert p["listen/exit_on_failure"] is True
    assert p["connect/endpoints"] == ["tcp/10.1.1.1:7447"]


def test_zenoh_config_file_is_the_base(tmp_path) -> None:
    f = tmp_path / "z.json5"
    f.write_text('{ mode: "peer", listen: { endpoints: ["tcp/127.0.0.1:7998"] } }')
    conf = zenoh_config(CommonConfig(zenoh_config=str(f)))
    assert "7998" in conf.get_json("listen/endpoints")
    g = tmp_path / "c.json5"
    g.write_text('{ mode: "client", connect: { endpoints: ["tcp/10.9.9.9:7447"] } }')
    conf = zenoh_config(CommonConfig(mode="client", zenoh_config=str(g)))
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/10.9.9.9:7447"]
    conf = zenoh_config(CommonConfig(mode="client", zenoh_config=str(g), connect=["tcp/h:1"]))
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/h:1"]


def _exchange(pub_session: zenoh.Session, sub_session: zenoh.Session, k: str, collect) -> None:
    """Publish until one message arrives (declarations propagate asynchronously)."""
    c = collect(sub_session, k)
    pub = declare_publisher(pub_session, k)
    try:
        for _ in range(250):
            pub.put(b"{}")
            if c.arrived(1, timeout=0.02):
                return
        c.wait(1, timeout=0.1)
    finally:
        pub.undeclare()


def test_peers_find_each_other_and_survive_the_hub_restarting(
    zenoh_session_factory: Callable[..., zenoh.Session],
    common_config: CommonConfig,
    rig: str,
    collect,
) -> None:
    hub = zenoh.open(zenoh_config(common_config))  # first: it binds the well-known port
    try:
        a = zenoh_session_factory()
        b = zenoh_session_factory()
        _exchange(a, b, key(rig, "x/1"), collect)
        _exchange(hub, b, key(rig, "x/2"), collect)
    finally:
        hub.close()
    # the rendezvous process is gone: the others still talk over their direct links ...
    _exchange(a, b, key(rig, "x/3"), collect)
    # ... and a newcomer (binding the well-known port itself) reaches both
    c = zenoh_session_factory()
    _exchange(c, a, key(rig, "x/4"), collect)
    _exchange(b, c, key(rig, "x/5"), collect)


def test_answerer_serves_the_current_value(
    zenoh_session_factory: Callable[..., zenoh.Session], rig: str, wait_until
) -> None:
    server, client = zenoh_session_factory(), zenoh_session_factory()
    value: list[bytes | None] = [None]

    def provider() -> bytes | None:
        if value[0] == b"boom":
            raise RuntimeError("provider failed")
        return value[0]

    k = key(rig, "ident/estimates")
    ans = Answerer(server, k, provider)
    try:
        # until the queryable is known to the client, a get returns nothing
        def answered() -> bool:
            try:
                return bool(query(client, k, timeout_s=1.0))
            except QueryError:
                return True

        wait_until(answered, timeout=10)
        with pytest.raises(QueryError, match="no value yet"):
            query(client, k)
        value[0] = b'{"peg_width": {"value": 0.0127}}'
        assert query(client, k) == [(k, value[0])]
        value[0] = b'{"v": 2}'
        assert query(client, key(rig, "ident/*")) == [(k, b'{"v": 2}')]
        value[0] = b"boom"
        with pytest.raises(QueryError, match="provider failed"):
            query(client, k)
    finally:
        ans.stop()
    assert query(client, k, timeout_s=0.5) == []

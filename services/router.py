"""``propid router``: the lab's Zenoh router, from the eclipse-zenoh package (no zenohd needed).

Opens a Zenoh session in ``mode: "router"`` (the same router core as zenohd) from the JSON5
file ``router.config`` (deploy/router.json5: mutual TLS, user/password, access control),
holds the liveliness token ``propid/<rig>/alive/router`` and publishes health on
``propid/<rig>/health/router`` (connected clients and routers) like every propid process,
until SIGINT/SIGTERM. Supervision is the service manager's (deploy/systemd, ``Restart=``).

Before anything opens, the file is checked (services/router_config.py): its mode, its TLS
files (the router's certificate valid now and signed by the lab CA), its user/password
dictionary and its access-control rules; a problem is a ConfigError naming the Zenoh key
(exit 2, nothing started). ``router.listen`` replaces the file's listen endpoints (e.g. to
bind one address).
"""

from __future__ import annotations

import json
import logging
import math
import sys
import threading
from dataclasses import dataclass, field

import zenoh

from propid.core.errors import ConfigError

from .config import CommonConfig, _check_endpoints, register_section
from .health import Health, Snapshot
from .router_config import check_router_file

PROCESS = "router"
_log = logging.getLogger("propid.router")


@dataclass
class Config:
    """``[router]``: ``config`` the Zenoh JSON5 router file (required), ``listen`` endpoints
    replacing the file's (empty = the file's), ``health_period_s`` the health period (s).
    Health and liveliness go under ``propid/<common.rig>/``."""

    common: CommonConfig = field(default_factory=CommonConfig)
    config: str = "/etc/propid/router.json5"
    listen: list[str] = field(default_factory=list)
    health_period_s: float = 1.0

    def __post_init__(self) -> None:
        _check_endpoints("router.listen", self.listen)
        if not (math.isfinite(self.health_period_s) and self.health_period_s > 0):
            raise ConfigError(
                "router.health_period_s", "a positive number (s)", self.health_period_s
            )


register_section("router", Config)


def router_zenoh_config(config: Config) -> zenoh.Config:
    """The checked Zenoh config of the router (ConfigError naming the cause otherwise)."""
    check_router_file(config.config)
    try:
        conf = zenoh.Config.from_file(config.config)
    except zenoh.ZError as e:
        raise ConfigError(
            "router.config", f"a valid Zenoh JSON5 config ({e})", config.config
        ) from None
    if config.listen:
        conf.insert_json5("listen/endpoints", json.dumps(config.listen))
    return conf


class _Counts:
    """Connected clients/peers/routers, read on the health thread."""

    def __init__(self, session: zenoh.Session) -> None:
        self.session = session

    def snapshot(self) -> Snapshot:
        counts = {"clients": 0, "peers": 0, "routers": 0}
        for t in self.session.info.transports():
            kind = str(getattr(t, "whatami", "")).lower()
            for name in ("client", "peer", "router"):
                if name in kind:
                    counts[name + "s"] += 1
        return Snapshot(counts=counts)


def main(config: Config, stop: threading.Event | None = None) -> int:
    """Run the router until SIGINT/SIGTERM (or ``stop``); 0 on a clean stop, 1 when the
    router cannot open (e.g. its port is taken), 2 on a bad router file."""
    from .runtime import install_stop_signals

    stop = stop or threading.Event()
    try:
        conf = router_zenoh_config(config)
    except ConfigError as e:
        print(f"propid router: error: {e}", file=sys.stderr)
        return 2
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as e:
        print(f"propid router: error: cannot open the router: {e}", file=sys.stderr)
        return 1
    restore = install_stop_signals(stop)
    with session:
        counts = _Counts(session)
        health = Health(
            session, config.common.rig, PROCESS, counts.snapshot, config.health_period_s
        )
        try:
            health.start()
            _log.info("router %s up (%s)", session.info.zid(), config.config)
            stop.wait()
        finally:
            health.stop()
            restore()
    return 0

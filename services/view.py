"""``propid view``: a live view of a rig in Foxglove (the ``foxglove-sdk`` WebSocket server).

Subscribes to the rig's 50 Hz samples and the segmenter's state, estimates and events, and
serves them to the Foxglove app (``ws://HOST:PORT``, default ``ws://127.0.0.1:8765``) on the
topics the recorder archives them under (``propid/<rig>/teleop/sample`` ...), each channel with
its JSON Schema from ``schemas/`` — so the layout ``deploy/foxglove-layout.json`` works both
live and on an archive opened in Foxglove. Every ``scene_every`` samples it also draws the
planar scene (and again whenever the estimates change) from the current estimates and the
last sample's tip pose (core/model/scene.py: table
line, hole, peg outline) as a ``foxglove.SceneUpdate`` on ``propid/<rig>/view/scene``, and
(``publish_scene``) puts it on that Zenoh key too, where the recorder archives it.

Bad input (undecodable JSON) is counted and reported once, never fatal. SIGINT/SIGTERM stop
it. Health ``health/view`` and liveliness ``alive/view`` while it runs.
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass, field
from typing import Any

from propid.core.errors import ConfigError
from propid.core.model.scene import scene_update

from .config import CommonConfig, register_section
from .session import ESTIMATES, EVENTS, SAMPLE, STATE, key

#: The Zenoh key (under ``propid/<rig>/``) of the scene, and its schema's name.
SCENE = "view/scene"
SCENE_SCHEMA = "foxglove.SceneUpdate"
#: topic suffix → schema name in ``schemas/`` (the recorder's names)
FORWARDED = {
    SAMPLE: "sample",
    STATE: "segmenter_state",
    ESTIMATES: "estimates_message",
    EVENTS: "event",
}


@dataclass
class Config:
    """``[view]``: ``host`` and ``ws_port`` of the WebSocket server (0 = any free port);
    ``scene_every`` samples between scene updates (10 = 5 Hz at 50 Hz); ``publish_scene``
    also puts the scene on ``propid/<rig>/view/scene`` for the recorder."""

    common: CommonConfig = field(default_factory=CommonConfig)
    host: str = "127.0.0.1"
    ws_port: int = 8765
    scene_every: int = 10
    publish_scene: bool = True

    def __post_init__(self) -> None:
        if not isinstance(self.ws_port, int) or not 0 <= self.ws_port <= 65535:
            raise ConfigError("view.ws_port", "a TCP port 0..65535 (0 = any)", self.ws_port)
        if not isinstance(self.scene_every, int) or self.scene_every < 1:
            raise ConfigError("view.scene_every", "an integer >= 1 (samples)", self.scene_every)
        if not self.host:
            raise ConfigError("view.host", "an address to serve on, e.g. 127.0.0.1", self.host)


register_section("view", Config)


def _schema(name: str) -> Any:
    import foxglove

    from propid.schemas import schema_text

    return foxglove.Schema(name=name, encoding="jsonschema", data=schema_text(name).encode("utf-8"))


class View:
    """The Foxglove channels of one rig and what is drawn on them (no Zenoh: ``handle``
    takes a key suffix and a payload, as the subscription delivers them)."""

    def __init__(self, rig: str, scene_every: int = 10, context: Any = None) -> None:
        import foxglove

        self.rig = rig
        self.scene_every = scene_every
        self.channels = {
            suffix: foxglove.Channel(
                key(rig, suffix), schema=_schema(name), message_encoding="json", context=context
            )
            for suffix, name in FORWARDED.items()
        }
        self.scene = foxglove.Channel(
            key(rig, SCENE), schema=_schema(SCENE_SCHEMA), message_encoding="json", context=context
        )
        self.props: dict[str, float] = {}
        self._last: dict[str, Any] | None = None  # the last sample (its pose)
        self.samples = 0
        self.scenes = 0
        self.bad = 0
        self.last_error = ""

    def handle(self, suffix: str, payload: bytes, log_ns: int) -> bytes | None:
        """Forward one message; the scene's JSON when this sample made one, else None."""
        ch = self.channels.get(suffix)
        if ch is None:
            return None
        try:
            msg = json.loads(payload)
        except ValueError as e:
            self.bad += 1
            self.last_error = f"{suffix}: not JSON: {e}"
            return None
        ch.log(payload, log_time=log_ns)
        if suffix == ESTIMATES:
            props = _values(msg.get("estimates") if isinstance(msg, dict) else None)
            changed, self.props = props != self.props, props
            if changed and self._last is not None:  # redraw at the last pose
                return self._draw(self._last, log_ns)
        elif suffix == SAMPLE and isinstance(msg, dict):
            self.samples += 1
            self._last = msg
            if (self.samples - 1) % self.scene_every == 0:
                return self._draw(msg, log_ns)
        return None

    def _draw(self, sample: dict[str, Any], log_ns: int) -> bytes | None:
        try:
            pose = (float(sample["x"]), float(sample["y"]), float(sample["theta"]))
            stamp = int(sample["stamp_ns"])
        except (KeyError, TypeError, ValueError) as e:
            self.bad += 1
            self.last_error = f"sample without a pose: {e}"
            self._last = None
            return None
        data = json.dumps(scene_update(self.props, pose, stamp)).encode()
        self.scene.log(data, log_time=log_ns)
        self.scenes += 1
        return data

    def close(self) -> None:
        for ch in (*self.channels.values(), self.scene):
            ch.close()


def _values(estimates: Any) -> dict[str, float]:
    """Property key → value of an estimates object (finite values only)."""
    out: dict[str, float] = {}
    if not isinstance(estimates, dict):
        return out
    for k, e in estimates.items():
        v = e.get("value") if isinstance(e, dict) else None
        if isinstance(v, int | float) and math.isfinite(v):
            out[k] = float(v)
    return out


def main(config: Config, session: Any, stop: threading.Event | None = None) -> int:
    """Serve until SIGINT/SIGTERM (or ``stop``); 0, or 1 when the port cannot be bound."""
    import sys

    import foxglove

    from .health import Health, Snapshot
    from .runtime import Inbox, install_stop_signals, setup_logging
    from .session import declare_publisher, suffix_of

    log = setup_logging(config.common.log_level, "view")
    rig = config.common.rig
    stop = stop or threading.Event()
    try:
        server = foxglove.start_server(name=f"propid {rig}", host=config.host, port=config.ws_port)
    except Exception as e:  # noqa: BLE001 - the SDK raises its own error types
        print(f"propid view: error: cannot serve on {config.host}:{config.ws_port}: {e}",
              file=sys.stderr)  # fmt: skip
        return 1
    view = View(rig, config.scene_every)
    inbox = Inbox()
    subs = [session.declare_subscriber(key(rig, s), inbox) for s in FORWARDED]
    pub = declare_publisher(session, key(rig, SCENE), lossless=False)
    restore = install_stop_signals(stop)

    def snap() -> Snapshot:
        counts = {"received": inbox.received, "dropped": inbox.drops, "samples": view.samples,
                  "scenes": view.scenes, "bad_input": view.bad}  # fmt: skip
        return Snapshot(counts=counts, last_error=view.last_error)

    print(f"propid view: ws://{config.host}:{server.port} (rig {rig}); open it in Foxglove "
          "and load deploy/foxglove-layout.json", flush=True)  # fmt: skip
    log.info("serving rig %s on ws://%s:%d", rig, config.host, server.port)
    try:
        with Health(session, rig, "view", snap):
            while not stop.is_set():
                item = inbox.get(timeout=0.1)
                if item is None:
                    continue
                scene = view.handle(suffix_of(rig, item.key), item.payload, item.recv_ns)
                if scene is not None and config.publish_scene:
                    pub.put(scene)
    finally:
        restore()
        for s in subs:
            s.undeclare()
        pub.undeclare()
        view.close()
        server.stop()
    return 0

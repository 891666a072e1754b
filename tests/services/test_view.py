"""``propid view`` over a real WebSocket connection speaking the Foxglove protocol: channels
advertised with their JSON schemas, subscribe, messages that validate; the scene also on Zenoh
(for the recorder) and the recorder's schema name for it."""

from __future__ import annotations

import asyncio
import json
import struct
import threading
from typing import Any

import jsonschema
import pytest

from propid.core.sim.trial import TrialConfig, run_trial
from propid.core.stream.decimate import Decimator
from propid.core.stream.messages import encode_sample
from propid.services.layout import layout
from propid.services.recorder import _load_schema_bytes, schema_name_for
from propid.services.session import declare_publisher, key

pytestmark = pytest.mark.processes

SUBPROTOCOL = "foxglove.sdk.v1"
TOPICS = ("teleop/sample", "ident/state", "ident/estimates", "ident/events", "view/scene")


def _samples() -> list[Any]:
    dec = Decimator()
    return [s for raw, _ in run_trial(TrialConfig(seed=0)) for s in dec.update(raw)]


async def _client(url: str, done: threading.Event, want: set[str], limit: int) -> dict[str, Any]:
    """Connect, read the advertisement, subscribe to every channel, collect messages until a
    message of every topic in ``want`` came (at most ``limit`` messages)."""
    import websockets

    async with websockets.connect(url, subprotocols=[SUBPROTOCOL]) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        channels: dict[int, dict[str, Any]] = {}
        info: dict[str, Any] = {}
        while len(channels) < len(TOPICS):
            msg = json.loads(await asyncio.wait_for(ws.recv(), 30))
            if msg["op"] == "serverInfo":
                info = msg
            elif msg["op"] == "advertise":
                channels.update({c["id"]: c for c in msg["channels"]})
        subs = {i: cid for i, cid in enumerate(channels)}
        await ws.send(
            json.dumps(
                {
                    "op": "subscribe",
                    "subscriptions": [{"id": i, "channelId": c} for i, c in subs.items()],
                }
            )
        )
        done.set()  # subscribed: the publisher may start
        got: dict[str, list[Any]] = {}
        for _ in range(limit):
            try:
                data = await asyncio.wait_for(ws.recv(), 30)
            except TimeoutError:
                break  # nothing more is coming: the asserts say what is missing
            if isinstance(data, str):
                continue
            assert data[0] == 1  # MESSAGE_DATA
            sub_id, _log_ns = struct.unpack_from("<IQ", data, 1)
            topic = channels[subs[sub_id]]["topic"]
            got.setdefault(topic, []).append(json.loads(data[13:]))
            if want <= set(got) and any(_has_peg(m) for m in got.get(_scene_topic(want), [])):
                break
        return {"info": info, "channels": list(channels.values()), "got": got}


def _scene_topic(want: set[str]) -> str:
    return next(t for t in want if t.endswith("view/scene"))


def _has_peg(scene: dict[str, Any]) -> bool:
    return any(e["id"] == "peg" and e["lines"] for e in scene["entities"])


def test_view_serves_the_foxglove_protocol(
    rig, zsession, start_service, wait_alive, collect, free_port_factory, tmp_path
) -> None:
    ws_port = free_port_factory()
    # the recorder archives what this test checks, the scenes: the trial below is published
    # at full speed, and on a busy machine the segmenter's per-sample state may DROP at the
    # recorder by design (services/session.py STREAM_QOS), which its exit code reports (CI
    # once: seq_gaps 13, exit 1)
    rec = start_service(
        "record", "--out", str(tmp_path / "arch"), "--include", "view/*", name="recorder"
    )
    start_service("segmenter", name="segmenter")
    view = start_service("view", "--ws-port", str(ws_port), name="view")
    wait_alive(zsession, rig, "segmenter")
    wait_alive(zsession, rig, "view")
    wait_alive(zsession, rig, "recorder")
    scenes = collect(zsession, key(rig, "view/scene"))
    pub = declare_publisher(zsession, key(rig, "teleop/sample"))
    samples = _samples()
    subscribed = threading.Event()

    def publish() -> None:
        assert subscribed.wait(30)
        for i, s in enumerate(samples):
            pub.put(encode_sample(s, i))

    t = threading.Thread(target=publish, daemon=True)
    t.start()
    want = {key(rig, s) for s in TOPICS}
    out = asyncio.run(_client(f"ws://127.0.0.1:{ws_port}", subscribed, want, 20 * len(samples)))
    t.join(60)
    assert out["info"]["name"] == f"propid {rig}"
    chans = {c["topic"]: c for c in out["channels"]}
    assert set(chans) == want, view.output()
    validators = {}
    for topic, c in chans.items():
        assert c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema"
        schema = json.loads(c["schema"])
        jsonschema.Draft202012Validator.check_schema(schema)
        validators[topic] = jsonschema.Draft202012Validator(schema)
    assert chans[key(rig, "view/scene")]["schemaName"] == "foxglove.SceneUpdate"
    assert set(out["got"]) == want, (sorted(out["got"]), view.output())
    for topic, msgs in out["got"].items():
        for m in msgs:
            validators[topic].validate(m)
    scene = out["got"][key(rig, "view/scene")][-1]
    assert {e["id"] for e in scene["entities"]} >= {"table", "peg"}
    # the same scenes on Zenoh, where the recorder archives them
    zs = scenes.wait(1, timeout=30)
    validators[key(rig, "view/scene")].validate(json.loads(zs[0][1]))
    assert view.stop() == 0, view.output()
    # the recorder archived the scene under Foxglove's schema name: the layout works on it
    assert rec.stop() == 0, rec.output()
    from propid.services.archive import iter_messages

    archived = [m for m in iter_messages([tmp_path / "arch"]) if m.topic.endswith("view/scene")]
    assert archived and {m.schema_name for m in archived} == {"foxglove.SceneUpdate"}
    validators[key(rig, "view/scene")].validate(json.loads(archived[-1].data))


def test_recorder_names_the_scene_schema_for_foxglove() -> None:
    assert schema_name_for("propid/rig9/view/scene") == "foxglove.SceneUpdate"
    data = _load_schema_bytes("foxglove.SceneUpdate")
    assert data is not None and json.loads(data)["title"] == "foxglove.SceneUpdate"


def test_shipped_layout_is_the_generated_one() -> None:
    from pathlib import Path

    shipped = json.loads(
        (Path(__file__).parents[2] / "deploy" / "foxglove-layout.json").read_text()
    )
    assert shipped == layout("rig1")
    text = json.dumps(shipped)
    for part in ('"propid/rig1/teleop/sample\\".fy', "propid/rig1/view/scene", "StateTransitions",
                 "propid/rig1/ident/estimates", "ThreeDee"):  # fmt: skip
        assert part in text


def test_bad_input_is_counted_not_fatal() -> None:
    import foxglove

    from propid.services.view import View

    view = View("rigbad", scene_every=1, context=foxglove.Context())
    try:
        assert view.handle("teleop/sample", b"{not json", 1) is None
        assert view.handle("teleop/sample", b'{"x": 1}', 2) is None  # no pose: no scene
        assert view.bad == 2 and "pose" in view.last_error
        good = b'{"stamp_ns": 5, "x": 0.01, "y": 0.02, "theta": 0.0}'
        scene = view.handle("teleop/sample", good, 3)
        assert scene is not None and view.scenes == 1
        est = {"estimates": {"peg_width": {"value": 0.0127}, "peg_length": {"value": 0.0525}}}
        redraw = view.handle("ident/estimates", json.dumps(est).encode(), 4)
        assert redraw is not None and _has_peg(json.loads(redraw))
    finally:
        view.close()

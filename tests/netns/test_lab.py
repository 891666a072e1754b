"""The lab network end to end: five hosts in namespaces, the shipped secure router config.

In order (each test relies on the ones before; the module's ``lab`` fixture is conftest's):
the router and the services start as deploy/README.md says; clients without credentials
(no user/password, a wrong password, no client certificate) are refused; the viewer's puts
on samples are denied (the segmenter never sees them); a trial's estimates asked from the
viewer with ``propid query`` equal ``propid identify`` of the recorder's archive to 1e-9;
cutting the ws host's link for 5 s is survived and the loss counted; a router restart is
survived. The summary lines are printed at the end (``hosts: 5`` ...).
"""

from __future__ import annotations

import json
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.netns

SUMMARY: dict[str, Any] = {}
SAMPLE_HZ = 50.0
SERVICES = ("recorder", "segmenter", "decimator")


def _alive(status: dict[str, Any], names: tuple[str, ...]) -> bool:
    return set(names) <= set(status.get("alive", []))


def _heard(status: dict[str, Any], names: tuple[str, ...]) -> bool:
    """Alive (liveliness tokens) and their health heard: a token is declared at start,
    the first health report follows it (services/status.py reads both)."""
    return _alive(status, names) and set(names) <= set(status.get("health", {}))


def _clients(status: dict[str, Any]) -> int:
    return int(status.get("health", {}).get("router", {}).get("counts", {}).get("clients", 0))


def test_router_and_hosts_start(lab: Any) -> None:
    lab.start("lab", "router", name="router")
    lab.start("store", "record", "--exclude", "health/*", name="recorder")
    lab.start("ws", "segmenter")
    lab.start("robot", "decimator")
    status = lab.wait_status(
        lambda s: _heard(s, ("router", *SERVICES)) and _clients(s) >= 4,
        60,
        "router, recorder, segmenter, decimator, and the router's report of 4 clients",
    )
    hosts = {lab.addr(h) for h in lab.hosts}
    assert len(hosts) == 5
    assert _clients(status) >= 4
    SUMMARY["hosts"] = len(lab.hosts)


def test_clients_without_credentials_are_refused(lab: Any) -> None:
    no_user = lab.etc / "viewer-nouser.toml"
    no_user.write_text(lab.host_toml("viewer", with_user=False))
    env = lab.env("viewer") | {"PROPID_CONFIG": str(no_user)}
    env.pop("PROPID_COMMON_PASSWORD")
    r = lab.run("viewer", "status", env=env)
    last = r.stderr.strip().splitlines()[-1]
    assert r.returncode == 2 and "requires a user and password" in last, r.stderr[-2000:]
    r = lab.run("viewer", "status", env=lab.env("viewer") | {"PROPID_COMMON_PASSWORD": "wrong"})
    last = r.stderr.strip().splitlines()[-1]
    assert r.returncode == 2 and "refused user 'viewer'" in last, r.stderr[-2000:]
    # a client with the CA but no certificate of its own (Zenoh directly, no propid checks)
    code = f"""
import json, zenoh
c = zenoh.Config()
c.insert_json5("mode", '"client"')
c.insert_json5("connect/endpoints", json.dumps(["tls/{lab.addr("lab")}:{lab.port}"]))
c.insert_json5("connect/timeout_ms", "3000")
c.insert_json5("transport/link/tls/root_ca_certificate", json.dumps("{lab.etc}/tls/ca.crt"))
c.insert_json5("transport/auth/usrpwd/user", '"viewer"')
c.insert_json5("transport/auth/usrpwd/password", json.dumps("{lab.passwords["viewer"]}"))
try:
    zenoh.open(c).close()
    print("OPENED")
except zenoh.ZError:
    print("REFUSED")
"""
    r = lab.python("viewer", code)
    assert r.stdout.strip().splitlines()[-1:] == ["REFUSED"], r.stdout + r.stderr[-2000:]
    SUMMARY["unauthenticated_refused"] = "yes"


def test_viewer_cannot_publish_samples(lab: Any) -> None:
    code = f"""
from propid.services.config import load_common
from propid.services.session import declare_publisher, key, open_session
with open_session(load_common()) as s:
    for suffix in ("teleop/sample", "teleop/raw", "ident/estimates"):
        pub = declare_publisher(s, key("{lab.rig}", suffix))
        for i in range(50):
            pub.put(b'{{"crafted": true, "seq": ' + str(i).encode() + b'}}')
        pub.undeclare()
print("PUT 150")
"""
    before = lab.status()
    r = lab.python("viewer", code, env=lab.env("viewer"))
    assert "PUT 150" in r.stdout, r.stderr[-2000:]
    # the segmenter and recorder report (health, ~1 Hz) after the puts: nothing arrived
    seq = {p: before["health"][p]["seq"] for p in ("segmenter", "recorder")}
    after = lab.wait_status(
        lambda s: all(s["health"].get(p, {}).get("seq", -1) >= seq[p] + 2 for p in seq),
        30,
        "two more health reports",
    )
    seg, rec = lab.counts(after, "segmenter"), lab.counts(after, "recorder")
    assert seg["received"] == 0 and seg.get("rejected", 0) == 0, seg
    rec0 = lab.counts(before, "recorder")
    # the recorder hears health (filtered out: --exclude health/*) and nothing else
    assert rec["received"] - rec["filtered"] == rec0["received"] - rec0["filtered"] == 0, rec
    assert rec["written"] == 0, rec
    SUMMARY["viewer_publish_denied"] = "yes"


def test_query_from_the_viewer_equals_the_archive(lab: Any) -> None:
    ctl = lab.start(
        "robot",
        "controller",
        *("--trials", "1", "--seed", "3", "--speed", "max"),
        *("--wait-for", "decimator", "--wait-for", "segmenter", "--wait-for", "recorder"),
    )
    assert ctl.p.wait(900) == 0, ctl.output()[-3000:]
    summ = ctl.summary()
    blocks, truth_blocks = int(summ["blocks"]), int(summ.get("truth_blocks", 0))

    def done(s: dict[str, Any]) -> bool:
        dec, seg, rec = (lab.counts(s, p) for p in ("decimator", "segmenter", "recorder"))
        if not (dec and seg and rec) or dec["received"] < blocks or dec["queued"]:
            return False
        if seg["samples"] < dec["published"] or seg["queued"] or seg["refine_pending"]:
            return False
        seg_out = sum(seg.get(f"published_{k}", 0) for k in ("state", "estimates", "events"))
        return bool(rec["written"] >= blocks + truth_blocks + dec["published"] + seg_out)

    status = lab.wait_status(done, 300, "the trial through decimator, segmenter, recorder")
    r = lab.run("viewer", "query", "estimates", "--compact")
    assert r.returncode == 0, r.stderr[-2000:]
    live = json.loads(r.stdout)
    rec = next(p for p in lab.procs if p.name == "recorder")
    assert rec.stop() == 0, rec.output()[-2000:]
    archive = lab.root / "archive"
    off = subprocess.run(
        [lab.propid, "identify", "--json", str(archive)],
        capture_output=True,
        text=True,
        env=lab.env("store"),
        timeout=600,
    )
    assert off.returncode == 0, off.stderr[-2000:]
    offline = json.loads(off.stdout)
    assert lab.counts(status, "segmenter")["dropped"] == 0
    for part in ("estimates", "chained"):
        a, b = live[part], offline[part]
        assert sorted(a) == sorted(b) and a, (part, a, b)
        for k in a:
            assert a[k]["n"] == b[k]["n"], (part, k)
            assert abs(a[k]["value"] - b[k]["value"]) <= 1e-9, (part, k, a[k], b[k])
            assert abs(a[k]["std"] - b[k]["std"]) <= 1e-9, (part, k, a[k], b[k])
    SUMMARY["query_equals_identify"] = f"yes ({len(live['estimates'])} properties, 1e-9)"


def _segmenter(lab: Any) -> tuple[int, int, int]:
    """(samples, seq_gaps, pid) of the segmenter from the viewer's status."""
    s = lab.wait_status(lambda s: "segmenter" in s.get("health", {}), 60, "segmenter health")
    c = lab.counts(s, "segmenter")
    return int(c["samples"]), int(c["seq_gaps"]), int(s["health"]["segmenter"]["pid"])


def test_partition_of_the_ws_host_for_5_s(lab: Any) -> None:
    lab.start("store", "record", "--out", str(lab.root / "archive2"), name="recorder")
    lab.start(
        "robot",
        "controller",
        *("--trials", "0", "--speed", "1", "--pause", "0.5"),
        *("--wait-for", "decimator", "--wait-for", "segmenter", "--wait-for", "recorder"),
        name="controller-forever",
    )
    samples0, _, _ = _segmenter(lab)
    lab.wait_status(
        lambda s: lab.counts(s, "segmenter").get("samples", 0) > samples0 + 2 * SAMPLE_HZ,
        120,
        "samples flowing to the segmenter",
    )
    samples1, gaps1, pid1 = _segmenter(lab)
    lab.link("ws", up=False)
    cut = time.monotonic()
    try:
        during = lab.status()  # the viewer hears no segmenter health while ws is cut off
        threading.Event().wait(max(0.0, 5.0 - (time.monotonic() - cut)))  # the 5 s fault
    finally:
        lab.link("ws", up=True)
    assert during and "segmenter" not in during.get("health", {}), during
    lab.wait_status(
        lambda s: lab.counts(s, "segmenter").get("samples", 0) > samples1 + 10 * SAMPLE_HZ,
        120,
        "samples flowing again after the partition",
    )
    _, gaps2, pid2 = _segmenter(lab)
    assert pid2 == pid1  # the same segmenter process survived
    SUMMARY["partition_5s_lost_s"] = f"{(gaps2 - gaps1) / SAMPLE_HZ:.2f}"


def test_router_restart_is_survived(lab: Any) -> None:
    samples0, _, pid0 = _segmenter(lab)
    router = next(p for p in lab.procs if p.name == "router")
    assert router.stop() == 0, router.output()[-2000:]
    t0 = time.monotonic()
    lab.start("lab", "router", name="router2")
    lab.wait_status(
        lambda s: (
            _alive(s, ("router", *SERVICES))
            and lab.counts(s, "segmenter").get("samples", 0) > samples0 + SAMPLE_HZ
        ),
        180,
        "the services back through the new router",
    )
    recovered = time.monotonic() - t0
    _, _, pid1 = _segmenter(lab)
    assert pid1 == pid0
    SUMMARY["router_restart_recovered_s"] = f"{recovered:.1f}"


def test_summary(lab: Any, capsys: pytest.CaptureFixture[str]) -> None:
    keys = ("hosts", "unauthenticated_refused", "viewer_publish_denied")
    keys += ("partition_5s_lost_s", "router_restart_recovered_s")
    lines = [f"{k}: {SUMMARY.get(k, 'not measured')}" for k in keys]
    lines += [f"query_equals_identify: {SUMMARY.get('query_equals_identify', 'no')}"]
    (Path(lab.root) / "summary.txt").write_text("\n".join(lines) + "\n")
    with capsys.disabled():
        print("\n" + "\n".join(lines))
    assert all(k in SUMMARY for k in keys)

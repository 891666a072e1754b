"""Fault suite, the recorder's disk: write errors are counted, logged once per episode,
degrade its status with the reason; ``written`` is what reached disk; shutdown after write
errors prints the summary and exits 3 (services/recorder.py EXIT_WRITE_ERRORS), no traceback.

"Disk full" is a file-size limit (RLIMIT_FSIZE, SIGXFSZ ignored: writes fail with EFBIG as
they would with ENOSPC) set on the recorder process alone; the unusable directory at rotation
is the output folder replaced by a plain file for a while.
"""

from __future__ import annotations

import json
import resource
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

from propid.core.stream.raw import RAW_FIELDS
from propid.services.archive import iter_messages

pytestmark = pytest.mark.faults

_LIMIT = 2 * 2**20


def _fsize_limit() -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (_LIMIT, _LIMIT))


def _publish_raw(s: zenoh.Session, rig: str, n: int, seq0: int = 0) -> None:
    pub = s.declare_publisher(
        f"propid/{rig}/teleop/raw", congestion_control=zenoh.CongestionControl.BLOCK
    )
    rng = np.random.default_rng(seq0)
    for i in range(seq0, seq0 + n):
        cols = {k: rng.standard_normal(100).tolist() for k in RAW_FIELDS}
        d = {"stamp_ns": i * 10_000_000, "seq": i, "period_ns": 100_000, "n": 100}
        pub.put(json.dumps({**d, "columns": cols, "switch": [False] * 100}).encode())
    pub.undeclare()


def _on_disk(out: Path) -> int:
    return sum(1 for m in iter_messages([out]) if m.topic.endswith("teleop/raw"))


def test_disk_full_is_counted_logged_once_and_ends_with_a_summary(frig: Any, monitor: Any) -> None:
    out = frig.workdir / "archive"
    rec = frig.start(
        "record", "--out", str(out), "--set", "recorder.include=[\"teleop/raw\"]",
        name="recorder", preexec=_fsize_limit,
    )  # fmt: skip
    assert monitor.wait(lambda: "recorder" in monitor.health, 30)
    s = monitor.session  # open before the processes started: it knows their subscriptions
    _publish_raw(s, frig.rig, 600)
    ok = monitor.wait(lambda: monitor.counts("recorder").get("received", 0) >= 600, 60)
    assert ok, monitor.counts("recorder")
    assert monitor.wait(lambda: monitor.counts("recorder").get("queued", 1) == 0, 30)
    assert monitor.wait(lambda: "degraded" in monitor.statuses.get("recorder", set()), 20)
    h = monitor.health["recorder"]
    assert h["counts"]["write_errors"] >= 1 and h["counts"]["lost_on_write"] >= 1
    assert "lost_on_write" in h["last_error"] or "write_errors" in h["last_error"]
    rc = rec.stop()
    summary = json.loads(rec.output().strip().splitlines()[-1])["recorder"]
    assert rc == 3  # EXIT_WRITE_ERRORS
    assert summary["write_errors"] >= 1 and summary["lost_on_write"] >= 1
    assert summary["written"] + summary["lost_on_write"] == 600  # every message accounted for
    assert _on_disk(out) >= summary["written"]  # "written" is what reached disk, not attempted
    err = rec.errors()
    assert "Traceback" not in err
    assert err.count("losing data") == 1  # one log line for the episode


def test_unusable_folder_at_rotation_is_reported_and_recovers(frig: Any, monitor: Any) -> None:
    out = frig.workdir / "archive"
    rec = frig.start(
        "record", "--out", str(out), "--set", "recorder.include=[\"teleop/raw\"]",
        "--set", "recorder.max_file_mb=0.2", name="recorder",
    )  # fmt: skip
    assert monitor.wait(lambda: "recorder" in monitor.health, 30)
    s = monitor.session  # open before the processes started: it knows their subscriptions
    _publish_raw(s, frig.rig, 100)
    assert monitor.wait(lambda: monitor.counts("recorder").get("written", 0) >= 100, 30)
    moved = out.with_name("archive.moved")
    out.rename(moved)
    out.write_text("not a folder")
    _publish_raw(s, frig.rig, 200, seq0=100)
    ok = monitor.wait(lambda: monitor.counts("recorder").get("write_errors", 0) >= 1, 30)
    assert ok, monitor.counts("recorder")
    assert monitor.wait(lambda: monitor.counts("recorder").get("queued", 1) == 0, 30)
    out.unlink()
    moved.rename(out)
    errors = monitor.counts("recorder")["write_errors"]
    written = monitor.counts("recorder")["written"]
    _publish_raw(s, frig.rig, 100, seq0=300)
    assert monitor.wait(
        lambda: monitor.counts("recorder").get("written", 0) >= written + 100, 30
    ), monitor.counts("recorder")
    assert monitor.counts("recorder")["write_errors"] == errors  # recovered by itself
    assert "degraded" in monitor.statuses["recorder"]
    rc = rec.stop()
    assert rc == 3 and "Traceback" not in rec.errors()
    assert rec.errors().count("losing data") >= 1

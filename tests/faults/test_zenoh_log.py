"""Fault suite, Zenoh's own log: through Python logging to stderr, no colour codes off a
terminal, the port holder's self-dial (CONNECTION_TO_SELF) not logged, stdout only the
command's output (``propid status --json`` parses)."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
from typing import Any

import pytest

pytestmark = pytest.mark.faults


def test_stdout_is_only_the_output_and_self_dials_are_not_logged(frig: Any, monitor: Any) -> None:
    holder = frig.start("decimator")  # first: binds the shared port and dials itself
    other = frig.start("segmenter")
    assert monitor.wait(lambda: {"decimator", "segmenter"} <= set(monitor.health), 30)
    threading.Event().wait(3.0)  # three redial periods of the port holder
    env = {**frig.env, "PROPID_COMMON_ZENOH_LOG_LEVEL": "INFO"}
    st = subprocess.run(
        [sys.executable, "-m", "propid.services.cli", "status", "--json", "--wait", "1.5"],
        env=env,
        capture_output=True,
        timeout=60,
    )
    assert st.returncode == 0, st.stderr
    status = json.loads(st.stdout)  # nothing but the JSON on stdout
    assert {"decimator", "segmenter"} <= set(status["alive"])
    assert b"\x1b[" not in st.stderr  # no colour codes off a terminal
    assert b"zenoh" in st.stderr  # Zenoh's INFO lines came through logging, on stderr
    for p in (holder, other):
        p.stop()
        assert "CONNECTION_TO_SELF" not in p.errors() and "\x1b[" not in p.errors()
        assert "CONNECTION_TO_SELF" not in p.output()

"""services/runtime.Supervisor: restart what dies, stop everything (SIGTERM, then SIGKILL)."""

from __future__ import annotations

import os
import signal
import sys
import threading
from collections.abc import Callable

from propid.services.runtime import Supervisor

SLEEP = [sys.executable, "-c", "import time; time.sleep(120)"]
FAIL = [sys.executable, "-c", "import sys; sys.exit(3)"]
STUBBORN = [
    sys.executable,
    "-c",
    "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
    "print('ready', flush=True); time.sleep(120)",
]


def test_supervisor_restarts_and_stops_all(wait_until: Callable, tmp_path) -> None:
    logs: dict[str, object] = {}

    def output(name: str):
        logs[name] = f = (tmp_path / f"{name}.log").open("w")
        return f

    sup = Supervisor(
        {"sleeper": SLEEP, "failer": FAIL, "stubborn": STUBBORN},
        backoff_s=0.05,
        max_backoff_s=0.2,
        term_timeout_s=1.0,
        output=output,
    )
    stop = threading.Event()
    result: list[dict] = []
    t = threading.Thread(target=lambda: result.append(sup.run(stop, poll_s=0.02)))
    t.start()
    try:
        wait_until(lambda: sup.restarts["failer"] >= 2, timeout=30)
        wait_until(lambda: sup.pids()["sleeper"] is not None, timeout=10)
        wait_until(lambda: "ready" in (tmp_path / "stubborn.log").read_text(), timeout=30)
        first = sup.pids()["sleeper"]
        os.kill(first, signal.SIGKILL)
        wait_until(lambda: sup.pids()["sleeper"] not in (None, first), timeout=30)
        assert sup.restarts["sleeper"] == 1
    finally:
        stop.set()
        t.join(timeout=30)
        for f in logs.values():
            f.close()  # type: ignore[attr-defined]
    assert not t.is_alive()
    rc = result[0]
    assert rc["sleeper"] == -signal.SIGTERM  # stopped by SIGTERM
    assert rc["stubborn"] == -signal.SIGKILL  # ignored SIGTERM: killed after the timeout
    assert rc["failer"] in (3, -signal.SIGTERM, None)
    assert all(p is None for p in sup.pids().values())

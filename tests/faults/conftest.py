"""Fixtures of the fault-injection suite: bench/faults.py's process rig, one per test.

``frig`` -> ``Rig``: processes of one rig name on one free loopback port (``frig.start(...)``,
``frig.session()``), every process stopped by its PID at teardown (SIGCONT first, so a stopped
one can stop). ``monitor`` -> ``Monitor`` of ``frig``: arrival times per topic, latest health
and every status seen per process, every estimates message.
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

_BENCH = Path(__file__).resolve().parents[2] / "bench" / "faults.py"
_spec = importlib.util.spec_from_file_location("propid_bench_faults", _BENCH)
assert _spec is not None and _spec.loader is not None
faults = importlib.util.module_from_spec(_spec)
sys.modules["propid_bench_faults"] = faults
_spec.loader.exec_module(faults)


@pytest.fixture
def frig(tmp_path: Path) -> Iterator[Any]:
    rig = faults.Rig(tmp_path)
    try:
        yield rig
    finally:
        rig.stop_all()


@pytest.fixture
def monitor(frig: Any) -> Iterator[Any]:
    s = frig.session()
    mon = faults.Monitor(s, frig.rig)
    try:
        yield mon
    finally:
        mon.close()
        s.close()

"""Shared fixtures for tests that use Zenoh or start propid processes.

Every fixture cleans up what it starts (sessions closed, subscribers undeclared, processes
killed), and every wait has a timeout; nothing sleeps to synchronise.

Fixtures
--------
``free_port`` -> int
    A free TCP port on 127.0.0.1 (``free_port_factory()`` for more).
``rig`` -> str
    A rig name unique to the test (``t<hex>``), so stray traffic never mixes.
``common_config`` -> CommonConfig
    Embedded-default peer config on ``free_port`` (loopback, multicast scouting off) for ``rig``.
``service_env`` -> dict[str, str]
    Environment variables (``PROPID_COMMON_RIG``, ``PROPID_COMMON_PORT``) that make a child
    process join the test's mesh; ``start_service`` adds them already.
``zenoh_session_factory`` -> ``open(common: CommonConfig | None = None) -> zenoh.Session``
    Opens sessions (default ``common_config``), all closed at teardown.
``zsession`` -> zenoh.Session
    One session from the factory.
``collect`` -> ``collect(session, key_expr) -> Collector``
    Subscribes; ``Collector.wait(n, timeout=10.0) -> list[tuple[str, bytes]]`` blocks until
    ``n`` messages arrived (AssertionError naming what came on timeout); ``.arrived(n,
    timeout) -> bool`` the same without failing; ``.items``,
    ``.payloads()``, ``.json()``. Undeclared at teardown.
``wait_until`` -> ``wait_until(predicate, timeout=10.0, interval=0.01, message="") -> None``
    Polls ``predicate`` (on an Event wait, not a sleep) and fails with ``message`` on timeout.
``wait_alive`` -> ``wait_alive(session, rig, process, timeout=15.0) -> None``
    Blocks until the liveliness token ``propid/<rig>/alive/<process>`` exists.
``start_service`` -> ``start_service(*args, env=None, name=None) -> ServiceProcess``
    Starts ``python -m propid.services.cli <args>`` with ``service_env``; output goes to a file
    under ``tmp_path``. ``ServiceProcess``: ``.pid``, ``.poll()``, ``.wait(timeout)``,
    ``.stop(sig=SIGTERM, timeout=15.0) -> returncode`` (SIGKILL after the timeout),
    ``.kill()``, ``.output() -> str``. Every process is killed at teardown.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from propid.services.config import CommonConfig
from propid.services.session import ALIVE, key, open_session

# ---------------------------------------------------------------------------- ports, rigs


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def free_port_factory() -> Callable[[], int]:
    return _free_port


@pytest.fixture
def free_port() -> int:
    return _free_port()


@pytest.fixture
def rig() -> str:
    return "t" + uuid.uuid4().hex[:10]


@pytest.fixture
def common_config(free_port: int, rig: str) -> CommonConfig:
    return CommonConfig(rig=rig, port=free_port)


@pytest.fixture
def service_env(common_config: CommonConfig) -> dict[str, str]:
    return {
        "PROPID_COMMON_RIG": common_config.rig,
        "PROPID_COMMON_PORT": str(common_config.port),
    }


# ---------------------------------------------------------------------------- sessions


@pytest.fixture
def zenoh_session_factory(
    common_config: CommonConfig,
) -> Iterator[Callable[..., zenoh.Session]]:
    opened: list[zenoh.Session] = []

    def open_(common: CommonConfig | None = None) -> zenoh.Session:
        s = open_session(common or common_config)
        opened.append(s)
        return s

    try:
        yield open_
    finally:
        for s in reversed(opened):
            s.close()


@pytest.fixture
def zsession(zenoh_session_factory: Callable[..., zenoh.Session]) -> zenoh.Session:
    return zenoh_session_factory()


class Collector:
    """Messages received on a key expression (callback only appends under a lock)."""

    def __init__(self) -> None:
        self.items: list[tuple[str, bytes]] = []
        self._cond = threading.Condition()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        with self._cond:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes()))
            self._cond.notify_all()

    def arrived(self, n: int = 1, timeout: float = 10.0) -> bool:
        """True once ``n`` messages arrived, False after ``timeout`` s."""
        with self._cond:
            return self._cond.wait_for(lambda: len(self.items) >= n, timeout)

    def wait(self, n: int = 1, timeout: float = 10.0) -> list[tuple[str, bytes]]:
        ok = self.arrived(n, timeout)
        with self._cond:
            items = list(self.items)
        assert ok, f"expected {n} messages within {timeout} s, got {len(items)}: {items[-3:]}"
        return items

    def payloads(self) -> list[bytes]:
        with self._cond:
            return [p for _, p in self.items]

    def json(self) -> list[Any]:
        return [json.loads(p) for p in self.payloads()]


@pytest.fixture
def collect() -> Iterator[Callable[[zenoh.Session, str], Collector]]:
    subs: list[Any] = []

    def collect_(session: zenoh.Session, key_expr: str) -> Collector:
        c = Collector()
        subs.append(session.declare_subscriber(key_expr, c._on_sample))
        return c

    try:
        yield collect_
    finally:
        for s in subs:
            s.undeclare()


def _wait_until(
    predicate: Callable[[], Any], timeout: float = 10.0, interval: float = 0.01, message: str = ""
) -> None:
    tick = threading.Event()
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(message or f"condition not met within {timeout} s")
        tick.wait(interval)


@pytest.fixture
def wait_until() -> Callable[..., None]:
    return _wait_until


@pytest.fixture
def wait_alive() -> Callable[..., None]:
    def wait_alive_(session: zenoh.Session, rig: str, process: str, timeout: float = 15.0) -> None:
        seen = threading.Event()
        k = key(rig, f"{ALIVE}/{process}")

        def on_token(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                seen.set()

        sub = session.liveliness().declare_subscriber(k, on_token, history=True)
        try:
            assert seen.wait(timeout), f"{k} not alive within {timeout} s"
        finally:
            sub.undeclare()

    return wait_alive_


# ---------------------------------------------------------------------------- processes


class ServiceProcess:
    """A ``python -m propid.services.cli ...`` child with its output in a file."""

    def __init__(self, args: list[str], env: dict[str, str], log: Path) -> None:
        self.args = args
        self.log = log
        self._out = log.open("wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "propid.services.cli", *args],
            stdout=self._out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
        )

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> int | None:
        return self.proc.poll()

    def wait(self, timeout: float = 30.0) -> int:
        return self.proc.wait(timeout)

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 15.0) -> int:
        """Send ``sig``, wait up to ``timeout`` s, then SIGKILL; the return code."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.kill()
        return int(self.proc.wait(5))

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)

    def output(self) -> str:
        self._out.flush()
        return self.log.read_text(errors="replace")

    def close(self) -> None:
        self.kill()
        self._out.close()


@pytest.fixture
def start_service(
    service_env: dict[str, str], tmp_path: Path
) -> Iterator[Callable[..., ServiceProcess]]:
    procs: list[ServiceProcess] = []

    def start(*args: str, env: dict[str, str] | None = None, name: str | None = None):
        full = {k: v for k, v in os.environ.items() if not k.startswith("PROPID_")}
        full.update(service_env)
        full.update(env or {})
        log = tmp_path / f"{name or args[0]}-{len(procs)}.log"
        p = ServiceProcess(list(args), full, log)
        procs.append(p)
        return p

    try:
        yield start
    finally:
        for p in procs:
            p.close()

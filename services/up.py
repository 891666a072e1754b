"""``propid up``: every process of the running system as its own OS process, supervised.

Starts (in this order) the recorder, the decimator, the segmenter and the controller (each
``python -P -m propid.services.cli <name>`` with the same ``--config``/``--set``/common flags;
``-P`` so a ``propid`` folder in the current directory cannot shadow the installed package),
under ``runtime.Supervisor``: one that dies is restarted (with backoff); Ctrl-C or SIGTERM
stops them all cleanly (SIGTERM in reverse order, so the recorder finishes its file last).
``processes`` picks which to run (e.g. ``["decimator", "segmenter", "recorder"]`` on a real
rig, whose robot publishes ``teleop/raw`` itself; ``record`` is accepted for ``recorder``;
``view`` adds the Foxglove view, whose scene the recorder then archives).
With ``trials`` N > 0 the controller runs N trials and, once it exits normally, ``up`` stops
the others in pipeline order (decimator, segmenter, recorder: each drains what it has queued
before the next is asked to stop) and exits; 0 runs forever. ``out`` is the recorder's
archive folder. When the controller (the simulated rig) runs and ``common.arm_compliance`` is
not set, the children get the simulator's compliance, as ``propid demo`` does, so the
refinement compensates the simulated arm's deflection.

Two systems on one host never mix: in the embedded default (peer mode, no connect/listen)
``up`` refuses to start (exit 2, nothing started) when the well-known loopback port
``common.port`` is already held, e.g. by another ``up`` of this or another rig, saying how
to pick another ``--port``/``--rig``. ``up.join = true`` joins the running system on purpose.
"""

from __future__ import annotations

import logging
import signal
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from typing import Any

from propid.core.errors import ConfigError

from .config import CommonConfig, register_section
from .runtime import Supervisor

PROCESSES = ("recorder", "decimator", "segmenter", "controller")
#: every process ``up`` can run, in start order (``view`` only when asked for)
KNOWN = ("recorder", "decimator", "segmenter", "view", "controller")
_SUBCOMMAND = {"recorder": "record"}
_ALIASES = {"record": "recorder"}
#: the order in which a finished run is drained and stopped
_DRAIN_ORDER = ("decimator", "segmenter", "recorder")


@dataclass
class Config:
    """``[up]``: ``processes`` to run (a subset of recorder, decimator, segmenter,
    controller; "record" is read as "recorder"); ``trials`` for the controller, after which
    everything stops (0 = forever); ``out`` the recorder's archive folder ("" = the
    recorder's own ``recorder.out``); ``backoff_s`` / ``max_backoff_s`` the restart delays;
    ``term_timeout_s`` before SIGKILL on stop."""

    common: CommonConfig = field(default_factory=CommonConfig)
    processes: list[str] = field(default_factory=lambda: list(PROCESSES))
    trials: int = 0
    out: str = ""
    backoff_s: float = 0.5
    max_backoff_s: float = 10.0
    term_timeout_s: float = 15.0
    join: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.processes, str):
            self.processes = [p.strip() for p in self.processes.split(",") if p.strip()]
        self.processes = [_ALIASES.get(p, p) for p in self.processes]
        bad = [p for p in self.processes if p not in KNOWN]
        if bad or not self.processes:
            raise ConfigError("up.processes", f"a non-empty list among {KNOWN}", bad)
        if self.trials < 0:
            raise ConfigError("up.trials", "an integer >= 0 (0 = forever)", self.trials)


register_section("up", Config)


def commands(config: Config, passthrough: list[str]) -> dict[str, list[str]]:
    """The argv of each process (``passthrough``: the common flags given to ``up``)."""
    out: dict[str, list[str]] = {}
    for name in KNOWN:
        if name not in config.processes:
            continue
        argv = [sys.executable, "-P", "-m", "propid.services.cli", _SUBCOMMAND.get(name, name)]
        argv += passthrough
        if name == "recorder" and config.out:
            argv += ["--out", config.out]
        if name == "controller":
            argv += ["--trials", str(config.trials)]
            argv += [f"--wait-for={p}" for p in config.processes if p != "controller"]
        out[name] = argv
    return out


def _passthrough(config: Config) -> list[str]:
    """The common settings as flags for the children (the file and env they inherit)."""
    c = config.common
    args = ["--rig", c.rig, "--mode", c.mode, "--port", str(c.port), "--log-level", c.log_level]
    for ep in c.connect:
        args += ["--connect", ep]
    for ep in c.listen:
        args += ["--listen", ep]
    if "controller" in config.processes:
        args += _sim_compliance(c)
    return args


def port_taken(config: Config) -> str | None:
    """The refusal message when propid processes of another system (any rig) already meet
    on the embedded default's port, else None."""
    import socket

    c = config.common
    if config.join or c.mode != "peer" or c.connect or c.listen:
        return None
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.settimeout(1.0)
        if s.connect_ex(("127.0.0.1", c.port)) != 0:
            return None
    running = _running_processes(c)
    if not running:
        return None
    who = ", ".join(f"{rig}: {'/'.join(sorted(p))}" for rig, p in sorted(running.items()))
    return (
        f"tcp/127.0.0.1:{c.port} is already used by another propid system ({who}); start "
        f"this one apart with --port N --rig NAME (e.g. --port {c.port + 10} --rig "
        f"{c.rig}b), or set up.join = true to join it"
    )


def _running_processes(c: CommonConfig) -> dict[str, set[str]]:
    """rig → process names of the liveliness tokens heard through ``c.port`` ({} if none)."""
    import zenoh

    from .session import loopback_endpoint, open_session

    probe = CommonConfig(mode="client", connect=[loopback_endpoint(c.port)], port=c.port)
    out: dict[str, set[str]] = {}
    try:
        with open_session(probe) as session:
            for reply in session.liveliness().get("propid/*/alive/*", timeout=1.0):
                if reply.ok is not None:
                    parts = str(reply.ok.key_expr).split("/")
                    out.setdefault(parts[1], set()).add(parts[-1])
    except zenoh.ZError:
        return {}
    return out


def _sim_compliance(c: CommonConfig) -> list[str]:
    """``--set`` flags giving the children the simulated arm's compliance (the rig they
    measure), for the values the config leaves unset."""
    from propid.core.sim.world import sim_arm_compliance

    lin, ang = sim_arm_compliance()
    out = []
    if c.arm_compliance is None:
        out.append(f"--set=common.arm_compliance={lin!r}")
    if c.arm_angular_compliance is None:
        out.append(f"--set=common.arm_angular_compliance={ang!r}")
    return out


class _RunSupervisor(Supervisor):
    """The supervisor of ``up``: the controller of a finite run is not restarted once it
    exits with 0; ``finished`` is set instead, and the stop drains in pipeline order."""

    def __init__(self, commands: dict[str, list[str]], finite: bool, **kwargs: Any) -> None:
        super().__init__(commands, **kwargs)
        self.finite = finite
        self.finished = threading.Event()
        self.stop_event: threading.Event | None = None

    def _finished(self, c: Any, rc: int) -> bool:
        if not (self.finite and c.name == "controller" and rc == 0):
            return False
        if not self.finished.is_set():
            self.log.info("the controller finished its trials: stopping")
            self.finished.set()
            if self.stop_event is not None:
                self.stop_event.set()
        return True

    def _stop_all(self) -> None:
        if self.finished.is_set():
            for name in _DRAIN_ORDER:
                for c in self.children:
                    if c.name == name and c.proc is not None and c.proc.poll() is None:
                        _stop_one(c, self.term_timeout_s, self.log)
        super()._stop_all()


def _stop_one(c: Any, timeout_s: float, log: logging.Logger) -> None:
    c.proc.send_signal(signal.SIGTERM)
    try:
        c.last_rc = c.proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        log.warning("%s did not stop in %.0f s: killing", c.name, timeout_s)
        c.proc.kill()
        c.last_rc = c.proc.wait(5)


def main(config: Config, argv_config: list[str] | None = None) -> int:
    """Supervise until SIGINT/SIGTERM (or the end of a finite run); 0 when every child
    stopped cleanly, 2 when another system holds the port (:func:`port_taken`)."""
    from .runtime import install_stop_signals, setup_logging

    taken = port_taken(config)
    if taken:
        print(f"propid up: error: {taken}", file=sys.stderr)
        return 2
    log = setup_logging(config.common.log_level, "up")
    stop = threading.Event()
    restore = install_stop_signals(stop)
    cmds = commands(config, _passthrough(config) + list(argv_config or []))
    sup = _RunSupervisor(
        cmds,
        config.trials > 0 and "controller" in cmds,
        backoff_s=config.backoff_s,
        max_backoff_s=config.max_backoff_s,
        term_timeout_s=config.term_timeout_s,
        log=log,
    )
    log.info("starting %s (Ctrl-C stops all)", ", ".join(cmds))
    sup.stop_event = stop
    try:
        rcs = sup.run(stop)
    finally:
        restore()
    log.info("stopped: %s (restarts %s)", rcs, sup.restarts)
    return 0 if all(rc in (0, None, -15) for rc in rcs.values()) else 1

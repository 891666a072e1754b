"""``propid demo [--json] [--seed N] [--speed K|max] [--out DIR]``: one simulated trial end
to end through the real processes.

Starts a recorder, a decimator and a segmenter as their own OS processes (``python -m
propid.services.cli …``), then the controller, which waits for their liveliness tokens
(``--wait-for``) before its first block. Everything is awaited on events, never on fixed
sleeps: the controller's exit (its JSON summary carries the true geometry and the block
count), then the processes' own health reports (heard by the demo's session) until the
decimator has received every raw block, the segmenter has handled every sample the decimator
published and the recorder has written every message published (health is not recorded in
the demo archive, so the count is exact). Then the final estimates are asked of the
segmenter (``ident/estimates`` queryable), every process is stopped with SIGTERM (the
recorder finishes its file) and the estimates are printed against the truth.

``--json`` prints one JSON object ``{"estimates": {KEY: {"value", "std", ...}}, "truth":
{KEY: V}, "archive": FOLDER, "files": [...], "errors": {KEY: estimate − truth}, "within":
{KEY: bool}, "ok": bool, "processes": {...}, "seed", "speed"}``. Exit 0 when the run
completed (whatever the accuracy; ``ok`` says whether every property is within 1 mm, slope
0.01), 1 when a process failed or a wait timed out.

Each run uses a free loopback port of its own (the embedded default port is ignored), so two
demos never collide; ``--port P`` other than 7457 is used as given. The archive goes to
``--out`` (default: a new ``propid-demo-*`` folder under the system temp dir).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from propid.core.errors import ConfigError
from propid.core.model.properties import LENGTH_KEYS, PROPERTY_KEYS

from .config import DEFAULT_PORT, CommonConfig, register_section

#: Accuracy the issue asks of the demo: 1 mm on lengths, 0.01 on the slope.
TOLERANCE = {k: (1e-3 if k in LENGTH_KEYS else 1e-2) for k in PROPERTY_KEYS}


@dataclass
class Config:
    """``[demo]``: ``seed`` of the simulated trial, ``speed`` (× real time, or "max"),
    ``out`` the archive folder ("" = a new temp folder), ``json`` output, ``timeout_s`` for
    each wait (a stuck process fails the demo instead of hanging it), ``keep_logs`` keeps the
    processes' logs in ``<out>/logs`` (always kept on failure)."""

    common: CommonConfig = field(default_factory=CommonConfig)
    seed: int = 0
    speed: float | Literal["max"] = "max"
    out: str = ""
    json: bool = False
    timeout_s: float = 120.0
    keep_logs: bool = True

    def __post_init__(self) -> None:
        if self.speed != "max" and not (
            isinstance(self.speed, int | float) and math.isfinite(self.speed) and self.speed > 0
        ):
            raise ConfigError("demo.speed", "a positive number or 'max'", self.speed)
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ConfigError("demo.timeout_s", "a positive number (s)", self.timeout_s)


register_section("demo", Config)


class DemoError(RuntimeError):
    """A process failed or a wait timed out (the message says which, with its log tail)."""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class _Proc:
    """One child process with its output in a log file."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str], logdir: Path) -> None:
        self.name = name
        self.log = logdir / f"{name}.log"
        self._f = self.log.open("wb")
        self.p = subprocess.Popen(
            argv, env=env, stdin=subprocess.DEVNULL, stdout=self._f, stderr=subprocess.STDOUT
        )

    def tail(self, n: int = 15) -> str:
        try:
            lines = self.log.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return "\n".join(lines[-n:])

    def summary(self) -> dict[str, Any]:
        """The JSON line ``{"<name>": {...}}`` it printed at exit ({} if none)."""
        try:
            text = self.log.read_text(errors="replace")
        except OSError:
            return {}
        for line in reversed(text.splitlines()):
            if line.startswith("{"):
                try:
                    d = json.loads(line)
                except json.JSONDecodeError:
                    continue
                if isinstance(d, dict) and len(d) == 1:
                    return next(iter(d.values()))
        return {}

    def stop(self, timeout_s: float = 15.0) -> int:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        self._f.close()
        return int(self.p.returncode)


class _HealthWatch:
    """The latest health counts per process (the callback only stores; waits are on a
    Condition, woken by each report)."""

    def __init__(self, session: Any, rig: str) -> None:
        from propid.core.stream.messages import MessageError, decode_health

        from .session import HEALTH, key

        self.latest: dict[str, dict[str, int]] = {}
        self._cond = threading.Condition()

        def on_sample(sample: Any) -> None:
            try:
                h = decode_health(sample.payload.to_bytes())
            except MessageError:
                return
            with self._cond:
                self.latest[h.process] = dict(h.counts)
                self._cond.notify_all()

        self._sub = session.declare_subscriber(key(rig, f"{HEALTH}/*"), on_sample)

    def wait(self, process: str, pred: Any, timeout_s: float, procs: list[_Proc]) -> dict:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                counts = self.latest.get(process)
                if counts is not None and pred(counts):
                    return counts
                for p in procs:
                    if p.p.poll() is not None:
                        raise DemoError(f"{p.name} exited ({p.p.returncode}):\n{p.tail()}")
                left = deadline - time.monotonic()
                if left <= 0:
                    raise DemoError(f"timed out waiting for {process}: last health {counts}")
                self._cond.wait(min(left, 0.5))

    def close(self) -> None:
        self._sub.undeclare()


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-P", "-m", "propid.services.cli", *args]


def _child_env(common: CommonConfig) -> tuple[dict[str, str], float, float]:
    """The children's environment (ours without ``PROPID_*`` but ``PROPID_CONFIG``, plus the
    rig, port, log level, fast health and the arm compliance) and that compliance: the
    simulator's, known exactly, standing for a calibrated rig's (unless ``common`` gives the
    rig's own); (env, m/N, rad/(N·m))."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PROPID_")}
    if os.environ.get("PROPID_CONFIG"):
        env["PROPID_CONFIG"] = os.environ["PROPID_CONFIG"]
    from propid.core.sim.world import sim_arm_compliance

    c_lin, c_ang = sim_arm_compliance()
    if common.arm_compliance is not None:
        c_lin = common.arm_compliance
    if common.arm_angular_compliance is not None:
        c_ang = common.arm_angular_compliance
    env.update(
        {
            "PROPID_COMMON_ARM_COMPLIANCE": repr(c_lin),
            "PROPID_COMMON_ARM_ANGULAR_COMPLIANCE": repr(c_ang),
            "PROPID_COMMON_RIG": common.rig,
            "PROPID_COMMON_PORT": str(common.port),
            "PROPID_COMMON_LOG_LEVEL": common.log_level,
            "PROPID_DECIMATOR_HEALTH_PERIOD_S": "0.2",
            "PROPID_SEGMENTER_HEALTH_PERIOD_S": "0.2",
            "PROPID_RECORDER_HEALTH_PERIOD_S": "0.2",
        }
    )
    return env, c_lin, c_ang


def _run_controller(
    config: Config, env: dict[str, str], logdir: Path, procs: dict[str, _Proc]
) -> dict[str, Any]:
    """Start the controller (waiting for the services' liveliness) into ``procs``, await its
    exit while the services live; its JSON summary. Raises DemoError."""
    services = list(procs.values())
    ctl_argv = _cli(
        "controller",
        "--trials",
        "1",
        "--seed",
        str(config.seed),
        "--speed",
        str(config.speed),
        *("--wait-for", "recorder", "--wait-for", "decimator"),
        *("--wait-for", "segmenter"),
    )
    procs["controller"] = ctl = _Proc("controller", ctl_argv, env, logdir)
    deadline = time.monotonic() + config.timeout_s + 600
    while ctl.p.poll() is None:
        for p in services:
            if p.p.poll() is not None:
                raise DemoError(f"{p.name} exited ({p.p.returncode}):\n{p.tail()}")
        if time.monotonic() > deadline:
            raise DemoError(f"the controller did not finish:\n{ctl.tail()}")
        with contextlib.suppress(subprocess.TimeoutExpired):
            ctl.p.wait(0.5)
    ctl_rc = ctl.stop()
    ctl_sum = ctl.summary()
    if ctl_rc != 0 or not ctl_sum.get("trials"):
        raise DemoError(f"the controller failed ({ctl_rc}):\n{ctl.tail()}")
    return ctl_sum


@dataclass
class _Run:
    """What the demo heard once every process had handled everything: the controller's
    block counts and truth, the last health counts of each service, the segmenter's final
    estimates reply and state, and how many messages the segmenter published."""

    blocks: int
    truth_blocks: int
    truth: dict[str, float]
    dec: dict[str, int]
    seg: dict[str, int]
    rec: dict[str, int]
    reply: dict[str, Any]
    state: dict[str, Any]
    seg_out: int

    @property
    def n_samples(self) -> int:
        return int(self.dec["published"])


def _await_done(
    session: Any,
    watch: _HealthWatch,
    rig: str,
    ctl_sum: dict[str, Any],
    services: list[_Proc],
    timeout: float,
) -> _Run:
    """Wait (on health reports) until the decimator has every block, the segmenter every
    sample and its refinement, ask the final state and estimates, then wait until the
    recorder has written every message. Raises DemoError."""
    from .query import ask

    blocks = int(ctl_sum["blocks"])
    truth_blocks = int(ctl_sum.get("truth_blocks", 0))
    truth = {k: float(v) for k, v in ctl_sum["trials"][0]["geometry"].items()}
    dec = watch.wait(
        "decimator",
        lambda c: c.get("received", 0) + c.get("dropped", 0) >= blocks and c.get("queued", 1) == 0,
        timeout,
        services,
    )
    n_samples = int(dec["published"])
    seg = watch.wait(
        "segmenter",
        lambda c: (
            c.get("samples", 0) + c.get("dropped", 0) >= n_samples and c.get("queued", 1) == 0
        ),
        timeout,
        services,
    )
    # the joint refinement runs once the stream pauses: wait until it is done
    seg = watch.wait(
        "segmenter",
        lambda c: c.get("samples", 0) >= seg.get("samples", 0) and c.get("refine_pending", 0) == 0,
        timeout,
        services,
    )
    state = ask(session, rig, "state", min(timeout, 10.0)) or {}
    reply = ask(session, rig, "estimates", min(timeout, 10.0))
    if reply is None:
        raise DemoError("the segmenter did not answer the estimates query")
    if reply.get("refining"):
        raise DemoError(f"the segmenter's estimates are not final: {reply}")
    seg_out = sum(seg.get(f"published_{k}", 0) for k in ("state", "estimates", "events"))
    expected = blocks + truth_blocks + n_samples + seg_out
    rec = watch.wait(
        "recorder",
        lambda c: c.get("written", 0) + c.get("drops", 0) >= expected,
        timeout,
        services,
    )
    return _Run(blocks, truth_blocks, truth, dec, seg, rec, reply, state, seg_out)


def run_demo(config: Config) -> dict[str, Any]:
    """Run the demo; the output object (module docstring). Raises DemoError."""
    from .session import loopback_endpoint, open_session

    port = config.common.port if config.common.port != DEFAULT_PORT else free_port()
    common = replace(config.common, port=port)
    rig = common.rig
    out = Path(config.out) if config.out else Path(tempfile.mkdtemp(prefix="propid-demo-"))
    out.mkdir(parents=True, exist_ok=True)
    logdir = out / "logs"
    logdir.mkdir(exist_ok=True)
    env, c_lin, c_ang = _child_env(common)
    if common.mode != "peer" or common.connect or common.listen:
        raise DemoError("the demo runs on loopback only (no --mode/--connect/--listen)")
    procs: dict[str, _Proc] = {}
    # the demo's own session: an ephemeral listener, connected to the well-known port that
    # one of the children binds (binding it here would make the peers dial themselves)
    own = replace(common, connect=[loopback_endpoint(port)], listen=["tcp/127.0.0.1:0"])
    with open_session(own) as session:
        watch = _HealthWatch(session, rig)
        try:
            procs["recorder"] = _Proc(
                "recorder",
                _cli("record", "--out", str(out), "--set", 'recorder.exclude=["health/*"]'),
                env,
                logdir,
            )
            procs["decimator"] = _Proc("decimator", _cli("decimator"), env, logdir)
            procs["segmenter"] = _Proc("segmenter", _cli("segmenter"), env, logdir)
            services = list(procs.values())
            ctl_sum = _run_controller(config, env, logdir, procs)
            run = _await_done(session, watch, rig, ctl_sum, services, config.timeout_s)
        except BaseException:
            for p in procs.values():
                p.stop(5)
            raise
        finally:
            watch.close()
        rcs = {name: p.stop() for name, p in procs.items() if name != "controller"}
    compliance = {"m_per_n": c_lin, "rad_per_nm": c_ang}
    result = _result(config, common, run, procs["recorder"].summary(), out, compliance)
    failed = [n for n, rc in rcs.items() if rc != 0]
    if failed:
        raise DemoError(f"{failed} stopped with errors:\n" + procs[failed[0]].tail())
    if not config.keep_logs:
        shutil.rmtree(logdir, ignore_errors=True)
    return result


def _result(
    config: Config,
    common: CommonConfig,
    run: _Run,
    rec_sum: dict[str, Any],
    out: Path,
    compliance: dict[str, float],
) -> dict[str, Any]:
    """The output object (module docstring) of a completed run: ``common`` the children's
    (its port and rig), ``rec_sum`` the recorder's exit summary, ``out`` the archive folder
    (logs in ``out/logs``), ``compliance`` the arm compliance the children used."""
    logdir = out / "logs"
    estimates = run.reply.get("estimates", {})
    errors = {k: estimates[k]["value"] - run.truth[k] for k in PROPERTY_KEYS if k in estimates}
    within = {k: abs(errors.get(k, math.inf)) <= TOLERANCE[k] for k in PROPERTY_KEYS}
    seg, seg_out = run.seg, run.seg_out
    return {
        "estimates": estimates,
        "truth": run.truth,
        "archive": str(out),
        "chained": run.reply.get("chained", {}),
        "compliance": compliance,
        "files": rec_sum.get("files", []),
        "errors": errors,
        "within": within,
        "ok": all(within.values()),
        "seed": config.seed,
        "speed": config.speed,
        "port": common.port,
        "rig": common.rig,
        "trial": run.reply.get("trial"),
        "samples": run.n_samples,
        "subtask": run.state.get("subtask"),
        "processes": {
            "controller": {"blocks": run.blocks, "truth_blocks": run.truth_blocks},
            "decimator": {"published": run.n_samples, "dropped": run.dec.get("dropped", 0)},
            "segmenter": {k: seg.get(k, 0) for k in ("samples", "dropped", "rejected")}
            | {"published": seg_out},
            "recorder": {k: rec_sum.get(k, run.rec.get(k)) for k in ("written", "drops")},
        },
        "logs": str(logdir) if config.keep_logs else "",
    }


def main(config: Config) -> int:
    """``propid demo``: 0 when the run completed, 1 when it failed."""
    from .identify_cmd import format_table

    try:
        result = run_demo(config)
    except DemoError as e:
        print(f"propid demo: error: {e}", file=sys.stderr)
        return 1
    if config.json:
        print(json.dumps(result))
        return 0
    print(f"propid demo: seed {config.seed}, speed {config.speed}, {result['samples']} samples")
    print(format_table(result["estimates"], result["truth"]))
    n_ok = sum(result["within"].values())
    print(f"{n_ok}/{len(PROPERTY_KEYS)} properties within 1 mm (slope 0.01) of the truth")
    print(f"archive: {result['archive']}  (propid identify {result['archive']})")
    return 0

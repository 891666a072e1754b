"""A lab of five "hosts" in network namespaces, set up as deploy/README.md says.

``lab`` (module fixture) makes namespaces ``<p>-robot``, ``<p>-ws``, ``<p>-store``,
``<p>-lab`` (the router) and ``<p>-viewer`` plus ``<p>-sw`` holding a bridge; each host has
one veth ``eth0`` on the bridge with an address of ``10.231.7.0/24`` (only inside these
namespaces) and its loopback. Certificates come from deploy/make-certs.sh, the router file
is deploy/router.json5 and each host's config is deploy/propid.toml (deploy/router.toml on
the router host) with the README's edits: the paths under /etc/propid become the test's
folder, ``connect``/``user``/``tls_*`` are the host's. Processes are started with ``ip netns
exec <ns> propid <command>`` and the environment of the systemd units (``PROPID_CONFIG``,
``PROPID_COMMON_PASSWORD``), stopped by PID. Everything made is removed at teardown, even
on failure; where namespaces cannot be made the suite is skipped with the reason.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
SUBNET = "10.231.7"
HOSTS = {"lab": 1, "robot": 2, "ws": 3, "store": 4, "viewer": 5}
USERS = {"robot": "robot", "ws": "ws", "store": "store", "viewer": "viewer"}
PORT = 7447


def _run(*argv: str, check: bool = True, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run(argv, capture_output=True, text=True, check=check, timeout=timeout)


def _skip_reason() -> str | None:
    if sys.platform != "linux":
        return "network namespaces need Linux"
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is missing"
    if shutil.which("openssl") is None:
        r = subprocess.run(["apt-get", "install", "-y", "openssl"], capture_output=True)
        if r.returncode != 0 or shutil.which("openssl") is None:
            return "the openssl CLI is missing and apt-get could not install it"
    return None


class Proc:
    """A propid process in a namespace; output to ``<log>``."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str], log: Path) -> None:
        self.name = name
        self.log = log
        self._f = log.open("w")
        self.stopped = False
        self.p = subprocess.Popen(argv, stdout=self._f, stderr=subprocess.STDOUT, env=env)

    @property
    def pid(self) -> int:
        return self.p.pid

    def stop(self, timeout: float = 15.0) -> int:
        self.stopped = True
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        self._f.close()
        return int(self.p.returncode)

    def output(self) -> str:
        if not self._f.closed:
            self._f.flush()
        return self.log.read_text(errors="replace")

    def summary(self) -> dict[str, Any]:
        """The JSON line ``{"<name>": {...}}`` it printed at exit ({} if none)."""
        for line in reversed(self.output().splitlines()):
            if line.startswith("{"):
                try:
                    d = json.loads(line)
                except ValueError:
                    continue
                if isinstance(d, dict) and len(d) == 1:
                    return dict(next(iter(d.values())))
        return {}


class Lab:
    """The namespaces, files and processes of one lab (see the module docstring)."""

    def __init__(self, root: Path) -> None:
        self.prefix = "pl" + uuid.uuid4().hex[:6]
        self.root = root
        self.rig = "lab" + uuid.uuid4().hex[:6]
        self.made: list[str] = []
        self.procs: list[Proc] = []
        self.etc = root / "etc"
        self.passwords = {u: "pw-" + uuid.uuid4().hex[:12] for u in USERS.values()}
        self.propid = str(Path(sys.executable).with_name("propid"))
        self.hosts = dict(HOSTS)
        self.port = PORT

    # ----------------------------------------------------------------- network

    def ns(self, host: str) -> str:
        return f"{self.prefix}-{host}"

    def addr(self, host: str) -> str:
        return f"{SUBNET}.{HOSTS[host]}"

    def make_network(self) -> None:
        sw = self.ns("sw")
        _run("ip", "netns", "add", sw)
        self.made.append(sw)
        _run("ip", "-n", sw, "link", "add", "br0", "type", "bridge")
        _run("ip", "-n", sw, "link", "set", "br0", "up")
        for host in HOSTS:
            ns = self.ns(host)
            _run("ip", "netns", "add", ns)
            self.made.append(ns)
            port = f"v{HOSTS[host]}"
            _run(
                "ip", "-n", sw, "link", "add", port, "type", "veth",
                "peer", "name", "eth0", "netns", ns,
            )  # fmt: skip
            _run("ip", "-n", sw, "link", "set", port, "master", "br0", "up")
            _run("ip", "-n", ns, "addr", "add", f"{self.addr(host)}/24", "dev", "eth0")
            _run("ip", "-n", ns, "link", "set", "eth0", "up")
            _run("ip", "-n", ns, "link", "set", "lo", "up")

    def link(self, host: str, up: bool) -> None:
        _run("ip", "-n", self.ns(host), "link", "set", "eth0", "up" if up else "down")

    def cleanup(self) -> None:
        for p in reversed(self.procs):
            p.stop(10)
        for ns in reversed(self.made):
            _run("ip", "netns", "del", ns, check=False)
        self.made.clear()

    # ----------------------------------------------------------------- files

    def make_files(self) -> None:
        """CA and host certificates, the router's files and each host's propid.toml."""
        tls = self.etc / "tls"
        hosts = [f"router={self.addr('lab')}", *USERS.values()]
        _run(str(DEPLOY / "make-certs.sh"), str(tls), *hosts)
        users = "".join(f"{u}:{p}\n" for u, p in self.passwords.items())
        (self.etc / "router-users.txt").write_text(users)
        router = (DEPLOY / "router.json5").read_text().replace("/etc/propid", str(self.etc))
        (self.etc / "router.json5").write_text(router)
        lab = (DEPLOY / "router.toml").read_text().replace("/etc/propid", str(self.etc))
        (self.etc / "lab.toml").write_text(re.sub(r'rig = "\w+"', f'rig = "{self.rig}"', lab))
        for host, user in USERS.items():
            (self.etc / f"{host}.toml").write_text(self.host_toml(user))

    def host_toml(self, user: str, *, with_user: bool = True) -> str:
        """deploy/propid.toml with the README's edits for this host."""
        text = (DEPLOY / "propid.toml").read_text()
        text = text.replace("/etc/propid/tls/host.", f"/etc/propid/tls/{user}.")
        text = text.replace("/etc/propid", str(self.etc))
        text = text.replace("/var/lib/propid/archive", str(self.root / "archive"))
        text = text.replace("tls/router.lab:7447", f"tls/{self.addr('lab')}:{PORT}")
        text = re.sub(r'rig = "\w+"', f'rig = "{self.rig}"', text)
        user_line = f'user = "{user}"' if with_user else ""
        return re.sub(r'^user = "\w+"', user_line, text, flags=re.M)

    # ----------------------------------------------------------------- processes

    def env(self, host: str) -> dict[str, str]:
        env = {k: v for k, v in os.environ.items() if not k.startswith("PROPID_")}
        env["PROPID_CONFIG"] = str(self.etc / f"{host}.toml")
        if host in USERS:
            env["PROPID_COMMON_PASSWORD"] = self.passwords[USERS[host]]
        return env

    def argv(self, host: str, *args: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns(host), self.propid, *args]

    def start(self, host: str, *args: str, name: str | None = None) -> Proc:
        name = name or args[0]
        log = self.root / f"{host}-{name}-{len(self.procs)}.log"
        p = Proc(name, self.argv(host, *args), self.env(host), log)
        self.procs.append(p)
        return p

    def run(
        self, host: str, *args: str, env: dict[str, str] | None = None, timeout: float = 60
    ) -> subprocess.CompletedProcess:
        return subprocess.run(
            self.argv(host, *args),
            capture_output=True,
            text=True,
            env=env or self.env(host),
            timeout=timeout,
        )

    def python(
        self, host: str, code: str, env: dict[str, str] | None = None, timeout: float = 60
    ) -> subprocess.CompletedProcess:
        argv = ["ip", "netns", "exec", self.ns(host), sys.executable, "-c", code]
        return subprocess.run(argv, capture_output=True, text=True, env=env, timeout=timeout)

    def status(self) -> dict[str, Any]:
        """``propid status --json`` from the viewer ({} when it failed)."""
        r = self.run("viewer", "status", "--json", "--wait", "1.2")
        if r.returncode != 0:
            return {}
        try:
            return dict(json.loads(r.stdout))
        except ValueError:
            return {}

    def counts(self, status: dict[str, Any], process: str) -> dict[str, int]:
        return dict(status.get("health", {}).get(process, {}).get("counts", {}))

    def wait_status(self, pred: Any, timeout: float, what: str) -> dict[str, Any]:
        """Poll the viewer's status until ``pred(status)``; fail naming ``what``."""
        deadline = time.monotonic() + timeout
        last: dict[str, Any] = {}
        for _ in range(1000):
            for p in self.procs:
                if p.name != "controller" and not p.stopped and p.p.poll() is not None:
                    raise AssertionError(f"{p.name} exited ({p.p.returncode}):\n{p.output()}")
            last = self.status()
            if last and pred(last):
                return last
            if time.monotonic() > deadline:
                break
        raise AssertionError(f"timed out waiting for {what}; last status: {last}")


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Lab]:
    reason = _skip_reason()
    if reason:
        pytest.skip(reason)
    lab = Lab(tmp_path_factory.mktemp("lab"))
    try:
        try:
            lab.make_network()
        except subprocess.CalledProcessError as e:
            pytest.skip(f"cannot make network namespaces here: {e.stderr.strip()}")
        lab.make_files()
        yield lab
    finally:
        lab.cleanup()

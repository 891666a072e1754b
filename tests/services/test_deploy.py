"""deploy/: the router file, the host configs, the certificate script and the systemd units.

On loopback: ``propid router`` runs deploy/router.json5 (paths of the test's certificates),
clients with the right credentials meet through it, and bad input stops a process at start
with one line naming the cause and exit code 2 (wrong password, expired or foreign
certificate, unknown config key, a password on the command line). ``systemd-analyze verify``
passes on every unit.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from propid.core.errors import ConfigError
from propid.services import config as cfg
from propid.services.router import Config as RouterConfig
from propid.services.router_config import check_router_file

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
PROPID = str(Path(sys.executable).with_name("propid"))


def _openssl() -> None:
    if shutil.which("openssl") is None:
        subprocess.run(["apt-get", "install", "-y", "openssl"], capture_output=True)
    if shutil.which("openssl") is None:
        pytest.skip("the openssl CLI is missing and apt-get could not install it")


@pytest.fixture(scope="module")
def etc(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Certificates (make-certs.sh), the router files and a viewer config, as the README."""
    _openssl()
    etc = tmp_path_factory.mktemp("etc")
    mk = str(DEPLOY / "make-certs.sh")
    subprocess.run([mk, str(etc / "tls"), "router=127.0.0.1", "viewer"], check=True)
    env = os.environ | {"PROPID_CERT_DAYS": "-1"}
    subprocess.run([mk, str(etc / "tls"), "expired"], check=True, env=env)
    subprocess.run([mk, str(etc / "foreign"), "viewer"], check=True)
    (etc / "router-users.txt").write_text("viewer:pw-viewer\n")
    text = (DEPLOY / "router.json5").read_text().replace("/etc/propid", str(etc))
    (etc / "router.json5").write_text(text)
    (etc / "lab.toml").write_text(
        (DEPLOY / "router.toml").read_text().replace("/etc/propid", str(etc))
    )
    return etc


def _viewer_toml(etc: Path, port: int, rig: str, cert: str = "tls/viewer") -> Path:
    text = (DEPLOY / "propid.toml").read_text()
    text = text.replace("/etc/propid/tls/host.", f"{etc}/{cert}.").replace("/etc/propid", str(etc))
    text = text.replace("tls/router.lab:7447", f"tls/127.0.0.1:{port}")
    text = re.sub(r'^user = "\w+"', 'user = "viewer"', text, flags=re.M)
    text = re.sub(r'rig = "\w+"', f'rig = "{rig}"', text)
    p = etc / f"viewer-{cert.replace('/', '-')}-{port}.toml"
    p.write_text(text)
    return p


def _cli(*args: str, env: dict[str, str] | None = None, timeout: float = 60) -> Any:
    base = {k: v for k, v in os.environ.items() if not k.startswith("PROPID_")}
    return subprocess.run(
        [PROPID, *args], capture_output=True, text=True, env=base | (env or {}), timeout=timeout
    )


def _last_line(r: Any) -> str:
    lines = r.stderr.strip().splitlines()
    return lines[-1] if lines else ""


@pytest.fixture(scope="module")
def router(etc: Path) -> Iterator[dict[str, Any]]:
    """``propid router`` on a loopback port with the shipped file."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rig = "tdeploy" + os.urandom(3).hex()
    env = {"PROPID_CONFIG": str(etc / "lab.toml"), "PROPID_COMMON_RIG": rig}
    base = {k: v for k, v in os.environ.items() if not k.startswith("PROPID_")}
    p = subprocess.Popen(
        [PROPID, "router", "--set", f"router.listen=tls/127.0.0.1:{port}"],
        env=base | env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        yield {"port": port, "rig": rig, "proc": p}
    finally:
        p.terminate()
        try:
            p.wait(15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


pytestmark = pytest.mark.processes


def test_router_file_parses_and_is_locked_down(etc: Path) -> None:
    c = zenoh.Config.from_file(str(DEPLOY / "router.json5"))
    get = lambda k: json.loads(c.get_json(k))  # noqa: E731
    assert get("mode") == "router" and get("scouting/multicast/enabled") is False
    assert get("listen/endpoints") == ["tls/0.0.0.0:7447"]
    assert get("transport/link/protocols") == ["tls"]
    assert get("transport/link/tls/enable_mtls") is True
    acl = get("access_control")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    check_router_file(str(etc / "router.json5"))  # the certificates and dictionary are fine


def test_router_with_expired_certificate_is_refused(etc: Path) -> None:
    bad = etc / "router-expired.json5"
    bad.write_text((etc / "router.json5").read_text().replace("tls/router.", "tls/expired."))
    with pytest.raises(ConfigError, match="expired"):
        check_router_file(str(bad))
    r = _cli("router", "--config", str(etc / "lab.toml"), "--set", f"router.config={bad}")
    assert r.returncode == 2 and "has expired" in _last_line(r), r.stderr


def test_router_file_with_unknown_key_is_refused(etc: Path, tmp_path: Path) -> None:
    bad = tmp_path / "router.json5"
    bad.write_text((etc / "router.json5").read_text().replace("mode:", "mood: 1, mode:", 1))
    r = _cli("router", "--config", str(etc / "lab.toml"), "--set", f"router.config={bad}")
    assert r.returncode == 2 and "mood" in _last_line(r), r.stderr


def test_service_config_with_unknown_key_is_refused(etc: Path, tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text(_viewer_toml(etc, 1, "r").read_text().replace("[common]", "[common]\nrigg = 1"))
    r = _cli("status", "--config", str(p), env={"PROPID_COMMON_PASSWORD": "x"})
    assert r.returncode == 2 and "common.rigg" in _last_line(r), r.stderr


def test_certificates_are_checked_at_start(etc: Path) -> None:
    ok = dict(user="v", password="p", tls_ca=f"{etc}/tls/ca.crt")
    cfg.CommonConfig(**ok, tls_cert=f"{etc}/tls/viewer.crt", tls_key=f"{etc}/tls/viewer.key")
    with pytest.raises(ConfigError, match="has expired"):
        cfg.CommonConfig(**ok, tls_cert=f"{etc}/tls/expired.crt", tls_key=f"{etc}/tls/expired.key")
    with pytest.raises(ConfigError, match="foreign"):
        cfg.CommonConfig(
            **ok, tls_cert=f"{etc}/foreign/viewer.crt", tls_key=f"{etc}/foreign/viewer.key"
        )
    with pytest.raises(ConfigError, match="private key"):
        cfg.CommonConfig(**ok, tls_cert=f"{etc}/tls/viewer.crt", tls_key=f"{etc}/tls/expired.key")
    with pytest.raises(ConfigError, match="common.password"):
        cfg.CommonConfig(user="v")


def test_password_never_from_the_command_line_nor_in_dumps(etc: Path) -> None:
    p = _viewer_toml(etc, 1, "r")
    r = _cli("status", "--config", str(p), "--set", "common.password=hunter2")
    assert r.returncode == 2 and "never the command line" in _last_line(r), r.stderr
    r = _cli("status", "--config", str(p), "--print-config", env={"PROPID_COMMON_PASSWORD": "s3"})
    assert r.returncode == 0 and '"password": "***"' in r.stdout and "s3" not in r.stdout


def test_clients_meet_through_the_router(router: dict[str, Any], etc: Path) -> None:
    p = _viewer_toml(etc, router["port"], router["rig"])
    r = _cli("status", "--json", "--config", str(p), env={"PROPID_COMMON_PASSWORD": "pw-viewer"})
    assert r.returncode == 0, r.stderr[-2000:]
    assert "router" in json.loads(r.stdout)["alive"]


def test_wrong_password_is_refused_with_the_cause(router: dict[str, Any], etc: Path) -> None:
    p = _viewer_toml(etc, router["port"], router["rig"])
    r = _cli("status", "--config", str(p), env={"PROPID_COMMON_PASSWORD": "wrong"})
    assert r.returncode == 2 and "refused user 'viewer'" in _last_line(r), r.stderr[-2000:]


def test_foreign_or_expired_client_certificate_is_refused(
    router: dict[str, Any], etc: Path
) -> None:
    for cert, cause in (("foreign/viewer", "foreign"), ("tls/expired", "has expired")):
        p = _viewer_toml(etc, router["port"], router["rig"], cert=cert)
        r = _cli("status", "--config", str(p), env={"PROPID_COMMON_PASSWORD": "pw-viewer"})
        assert r.returncode == 2 and cause in _last_line(r), r.stderr[-2000:]


def test_router_section_checks() -> None:
    with pytest.raises(ConfigError, match="router.listen"):
        RouterConfig(listen=["nope"])


def test_systemd_units_verify(tmp_path: Path) -> None:
    if shutil.which("systemd-analyze") is None:
        r = subprocess.run(["apt-get", "install", "-y", "systemd"], capture_output=True)
        if r.returncode != 0 or shutil.which("systemd-analyze") is None:
            pytest.skip("systemd-analyze is missing and apt-get could not install systemd")
    units = sorted((DEPLOY / "systemd").glob("*.service"))
    assert {u.name for u in units} == {"propid-router.service", "propid@.service"}
    for u in units:
        text = u.read_text()
        for option in ("User=propid", "Restart=on-failure", "NoNewPrivileges=yes"):
            assert option in text, (u.name, option)
        assert "ProtectSystem=strict" in text and "PrivateTmp=yes" in text, u.name
        assert "ExecStart=/opt/propid/.venv/bin/propid " in text, u.name
        # verify checks that ExecStart exists: point it at this checkout's propid
        (tmp_path / u.name).write_text(text.replace("/opt/propid/.venv/bin/propid", PROPID))
    assert "ReadWritePaths=/var/lib/propid" in (DEPLOY / "systemd/propid@.service").read_text()
    assert "propid router" in (DEPLOY / "systemd/propid-router.service").read_text()
    names = ["propid-router.service", *(f"propid@{c}.service" for c in ("controller", "record"))]
    r = subprocess.run(
        ["systemd-analyze", "verify", *(str(tmp_path / n) for n in names)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert r.returncode == 0 and not r.stderr.strip(), r.stderr


def test_second_system_on_the_same_port_is_refused(
    common_config: Any, zsession: Any, free_port: int
) -> None:
    """Two systems on one host (services/up.py): ``up`` refuses when propid processes of any
    rig already meet on the port, naming them; nothing is started."""
    token = zsession.liveliness().declare_token(f"propid/{common_config.rig}/alive/segmenter")
    try:
        port = str(common_config.port)
        r = _cli("up", "--port", port, "--rig", "other", timeout=60)
    finally:
        token.undeclare()
    assert r.returncode == 2, r.stderr
    line = _last_line(r)
    assert f"tcp/127.0.0.1:{port} is already used by another propid system" in line
    assert f"{common_config.rig}: segmenter" in line and "--rig" in line
    assert "starting" not in r.stderr  # nothing started

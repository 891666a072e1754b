"""Checks of a Zenoh router file (deploy/router.json5) made before the router opens.

Zenoh parses the file (an unknown or misplaced key is refused by Zenoh's own parser) but
opens a router with a missing certificate, an expired one or a broken password dictionary
only to refuse every client later; :func:`check_router_file` says so at start instead.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import zenoh

from propid.core.errors import ConfigError

from .tls import check_certificate

_TLS = "transport/link/tls/"


def _get(conf: zenoh.Config, path: str) -> Any:
    try:
        return json.loads(conf.get_json(path))
    except (zenoh.ZError, ValueError):
        return None


def _endpoints(value: Any) -> list[str]:
    """A Zenoh endpoints value (a list, or a per-mode table) as the router's list."""
    if isinstance(value, dict):
        value = value.get("router", [])
    return [str(v) for v in value or []]


def load_router_file(path: str) -> zenoh.Config:
    """The Zenoh config of ``path``; ConfigError naming Zenoh's reason when it is refused."""
    if not Path(path).is_file():
        raise ConfigError("router.config", "an existing Zenoh JSON5 router file", path)
    try:
        return zenoh.Config.from_file(path)
    except zenoh.ZError as e:
        reason = str(e).split(" at /")[0].strip()
        raise ConfigError("router.config", f"a valid Zenoh config ({reason})", path) from None


def check_router_file(path: str) -> None:
    """ConfigError naming the key and the cause unless ``path`` is a usable router file."""
    conf = load_router_file(path)
    mode = _get(conf, "mode")
    if mode != "router":
        raise ConfigError(f"{path}: mode", '"router"', mode)
    listen = _endpoints(_get(conf, "listen/endpoints"))
    if any(ep.startswith(("tls/", "quic/")) for ep in listen):
        files = {
            k: _get(conf, _TLS + k)
            for k in ("listen_certificate", "listen_private_key", "root_ca_certificate")
        }
        for k, v in files.items():
            if not v:
                raise ConfigError(f"{path}: {_TLS}{k}", "a PEM file for tls/ endpoints", v)
        keys = tuple(f"{path}: {_TLS}{k}" for k in files)
        check_certificate(*files.values(), keys=keys)  # type: ignore[arg-type]
    dictionary = _get(conf, "transport/auth/usrpwd/dictionary_file")
    if dictionary:
        _check_dictionary(f"{path}: transport/auth/usrpwd/dictionary_file", dictionary)


def _check_dictionary(key: str, path: str) -> None:
    """One ``user:password`` per line, neither empty (Zenoh's format)."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as e:
        raise ConfigError(key, f"a readable user:password file ({e.strerror})", path) from None
    users = 0
    for n, line in enumerate(lines, 1):
        if not line.strip():
            continue
        user, sep, password = line.partition(":")
        if not sep or not user or not password:
            raise ConfigError(key, f"'user:password' lines (line {n} is not)", path)
        users += 1
    if users == 0:
        raise ConfigError(key, "at least one 'user:password' line", path)

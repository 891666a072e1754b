"""Why a client's Zenoh session did not open: unreachable router, refused certificate, or
refused credentials.

Zenoh says only "Unable to connect to any of [...]" whatever the cause. When that happens,
:func:`explain_open_failure` probes each ``connect`` endpoint once (a TCP connection and, for
``tls/`` endpoints, a TLS handshake with this host's certificate; only the endpoints the
config names) and returns an exit code and a one-line reason:

* nothing answers: 1, "no router reachable at ...";
* the TLS handshake fails: 2, the cause (router certificate not from our CA, name mismatch,
  our certificate refused by the router);
* the link opens but Zenoh was refused: 2, the router refused the user/password (or, with
  none set, requires one).
"""

from __future__ import annotations

import contextlib
import socket
import ssl

from .config import CommonConfig

_TIMEOUT_S = 3.0


def _host_port(endpoint: str) -> tuple[str, str, int] | None:
    proto, _, rest = endpoint.partition("/")
    rest = rest.split("#")[0].split("?")[0]
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit():
        return None
    return proto, host.strip("[]"), int(port)


def _tls_probe(common: CommonConfig, host: str, sock: socket.socket) -> str | None:
    """None when the handshake (and the router's verdict on our certificate) passes, else
    the reason."""
    ctx = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    ctx.load_verify_locations(cafile=common.tls_ca)
    ctx.load_cert_chain(common.tls_cert, common.tls_key)
    try:
        with ctx.wrap_socket(sock, server_hostname=host) as tls:
            tls.settimeout(0.5)
            with contextlib.suppress(TimeoutError):
                tls.recv(1)  # TLS 1.3: a refused client certificate arrives as an alert
    except ssl.SSLCertVerificationError as e:
        return f"the router's certificate is not accepted ({e.verify_message})"
    except ssl.SSLError as e:
        return f"the router refused this host's certificate {common.tls_cert} ({e.reason})"
    except OSError:
        return None
    return None


def explain_open_failure(common: CommonConfig, error: Exception) -> tuple[int, str]:
    """(exit code, one-line reason) for a failed ``open_session(common)``."""
    first = str(error).split(" at /")[0].strip()
    if common.mode != "client" or not common.connect:
        return 1, first
    reachable: list[str] = []
    for endpoint in common.connect:
        hp = _host_port(endpoint)
        if hp is None:
            continue
        proto, host, port = hp
        try:
            sock = socket.create_connection((host, port), timeout=_TIMEOUT_S)
        except OSError:
            continue
        with sock:
            if proto == "tls" and common.tls_ca:
                why = _tls_probe(common, host, sock)
                if why is not None:
                    return 2, f"{endpoint}: {why}"
        reachable.append(endpoint)
    if not reachable:
        return 1, f"no router reachable at {', '.join(common.connect)} ({first})"
    if not common.user:
        return 2, (
            f"the router at {reachable[0]} refused the session: it requires a user and "
            "password (set common.user and common.password in the config file or "
            "PROPID_COMMON_PASSWORD)"
        )
    return 2, (
        f"the router at {reachable[0]} refused user {common.user!r}: wrong password or unknown "
        "user (check common.password / PROPID_COMMON_PASSWORD against the router's dictionary)"
    )

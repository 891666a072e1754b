"""Certificate checks made at start, so a bad certificate stops a process with a clear reason.

Zenoh reports a refused TLS link only as "unable to connect"; :func:`check_certificate`
says why before anything starts: a missing file, a key that is not the certificate's, a
certificate not signed by the lab CA (foreign), or one expired or not yet valid. It runs a
TLS handshake between two in-memory ``ssl`` objects (no socket, no network): the
certificate as one side, the CA as the other side's trust store, exactly the chain check
the peer will make.
"""

from __future__ import annotations

import ssl
from pathlib import Path

from propid.core.errors import ConfigError

_REASONS = {
    10: "the certificate has expired",
    9: "the certificate is not yet valid",
    20: "the certificate is not signed by the CA (a foreign certificate)",
    21: "the certificate is not signed by the CA (a foreign certificate)",
    18: "the certificate is self-signed, not signed by the CA",
    19: "the certificate chain ends in a CA other than the given one",
    26: "the certificate is not meant for TLS clients/servers (extendedKeyUsage)",
}


def _readable(key: str, path: str) -> None:
    p = Path(path)
    if not p.is_file():
        raise ConfigError(key, "an existing PEM file", path)
    try:
        with p.open("rb"):
            pass
    except OSError as e:
        raise ConfigError(key, f"a readable PEM file ({e.strerror})", path) from None


def check_certificate(
    cert: str, private_key: str, ca: str, *, keys: tuple[str, str, str] = ("cert", "key", "ca")
) -> None:
    """ConfigError naming the cause unless ``cert`` (with ``private_key``) is valid now and
    signed by ``ca``; ``keys`` are the config keys named in the error."""
    k_cert, k_key, k_ca = keys
    for k, path in ((k_cert, cert), (k_key, private_key), (k_ca, ca)):
        _readable(k, path)
    server = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        server.load_cert_chain(cert, private_key)
    except ssl.SSLError as e:
        raise ConfigError(
            k_key, f"the private key of {k_cert} ({e.reason or e})", private_key
        ) from None
    client = ssl.SSLContext(ssl.PROTOCOL_TLS_CLIENT)
    client.check_hostname = False
    try:
        client.load_verify_locations(cafile=ca)
    except ssl.SSLError as e:
        raise ConfigError(k_ca, f"a PEM CA certificate ({e.reason or e})", ca) from None
    try:
        _handshake(client, server)
    except ssl.SSLCertVerificationError as e:
        reason = _REASONS.get(e.verify_code, e.verify_message)
        raise ConfigError(
            k_cert, f"a certificate valid now and signed by {ca}: {reason}", cert
        ) from None
    except ssl.SSLError as e:
        raise ConfigError(k_cert, f"a certificate usable for TLS ({e.reason or e})", cert) from None


def _handshake(client_ctx: ssl.SSLContext, server_ctx: ssl.SSLContext) -> None:
    """Drive a TLS handshake between two memory BIO pairs; raises the client's error."""
    c_in, c_out, s_in, s_out = (ssl.MemoryBIO() for _ in range(4))
    client = client_ctx.wrap_bio(c_in, c_out, server_side=False)
    server = server_ctx.wrap_bio(s_in, s_out, server_side=True)
    done = {"c": False, "s": False}
    for _ in range(20):
        for name, obj in (("c", client), ("s", server)):
            if done[name]:
                continue
            try:
                obj.do_handshake()
                done[name] = True
            except ssl.SSLWantReadError:
                pass
        s_in.write(c_out.read())
        c_in.write(s_out.read())
        if done["c"] and done["s"]:
            return
    raise ssl.SSLError("the TLS handshake did not complete")

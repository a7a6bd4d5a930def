"""TLS for every btexec server: the flags, the credentials and the secure-by-default bind.

The executive, the world and every skill server listen the same way, so this lives in the
skills SDK (which imports only the generated API) and the executive and the world import it.
Clients do not need it: the client package has its own small channel helper
(btexec.client.credentials), since it must not depend on a server library.

Secure by default: plaintext on an address other than loopback refuses to start unless the
operator says `--insecure`.
"""

from __future__ import annotations

import argparse
import ipaddress
import os
from dataclasses import dataclass
from pathlib import Path

import grpc

LOOPBACK_NAMES = ("localhost",)


class TlsConfigError(ValueError):
    """TLS cannot be set up as asked; one line naming the flag and the file."""


@dataclass(frozen=True)
class ServerTls:
    """PEM files: the server's certificate chain and key, and the CA of accepted clients
    (mTLS: with `client_ca`, a client without a certificate signed by it is refused)."""

    cert: str
    key: str
    client_ca: str = ""


def is_loopback(host: str) -> bool:
    """True for localhost, 127.0.0.0/8 and ::1 (brackets allowed)."""
    host = host.strip("[]")
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def read_pem(flag: str, path: str) -> bytes:
    """The bytes of a PEM file, or TlsConfigError naming the flag and the file."""
    try:
        data = Path(path).read_bytes()
    except OSError as error:
        raise TlsConfigError(f"{flag} {path}: cannot read: {error.strerror}") from None
    if b"-----BEGIN " not in data:
        raise TlsConfigError(f"{flag} {path}: not a PEM file (no -----BEGIN line)")
    return data


def server_credentials(tls: ServerTls) -> grpc.ServerCredentials:
    """gRPC server credentials from the PEM files (TlsConfigError naming a bad one)."""
    cert = read_pem("--tls-cert", tls.cert)
    key = read_pem("--tls-key", tls.key)
    client_ca = read_pem("--tls-client-ca", tls.client_ca) if tls.client_ca else None
    try:
        return grpc.ssl_server_credentials(
            [(key, cert)], root_certificates=client_ca, require_client_auth=client_ca is not None
        )
    except Exception as error:  # grpc raises a bare RuntimeError/ValueError for bad PEM
        raise TlsConfigError(f"--tls-cert/--tls-key: unusable: {error}") from None


def check_plaintext(listen: str, insecure: bool) -> None:
    """Refuses plaintext on a non-loopback address unless `insecure`; one line saying what
    to pass."""
    host = listen.rpartition(":")[0]
    if not insecure and not is_loopback(host):
        raise TlsConfigError(
            f"refusing to serve plaintext on {listen} (not loopback): pass --tls-cert and "
            "--tls-key (`btexec dev-certs DIR` makes a development set), or --insecure"
        )


def bind(server: grpc.aio.Server, listen: str, tls: ServerTls | None, insecure: bool) -> int:
    """Adds the listening port (TLS when `tls`); returns the bound port.

    TlsConfigError for plaintext refused or bad files; RuntimeError if the port cannot bind.
    """
    if tls is None:
        check_plaintext(listen, insecure)
        return server.add_insecure_port(listen)
    return server.add_secure_port(listen, server_credentials(tls))


# The certificate flags: (flag, help). The env name is the flag's, upper-cased (--tls-cert:
# PREFIX_TLS_CERT), so a flag and its variable cannot drift apart.
_PEM_FLAGS = (
    ("--tls-cert", "serve TLS with this certificate chain"),
    ("--tls-key", "its private key"),
    ("--tls-client-ca", "require client certificates signed by this CA (mTLS)"),
)


def add_server_flags(parser: argparse.ArgumentParser, env_prefix: str = "") -> None:
    """--tls-cert, --tls-key, --tls-client-ca and --insecure (env PREFIX_TLS_CERT, ... when
    `env_prefix` is given, e.g. BTEXEC)."""

    def env(name: str) -> str:
        return os.environ.get(f"{env_prefix}_{name}", "") if env_prefix else ""

    def note(name: str) -> str:
        return f"; env {env_prefix}_{name}" if env_prefix else ""

    group = parser.add_argument_group("TLS")
    for flag, help_text in _PEM_FLAGS:
        name = flag.removeprefix("--").replace("-", "_").upper()
        group.add_argument(flag, default=env(name), metavar="PEM", help=help_text + note(name))
    group.add_argument(
        "--insecure",
        action="store_true",
        default=env("INSECURE").lower() in ("1", "true", "yes"),
        help="allow plaintext on a non-loopback address (loopback is always allowed)"
        + note("INSECURE=1"),
    )


def server_tls(cert: str, key: str, client_ca: str = "") -> ServerTls | None:
    """The ServerTls the three flags ask for, None for plaintext; TlsConfigError if half
    given."""
    if not cert and not key:
        if client_ca:
            raise TlsConfigError("--tls-client-ca needs --tls-cert and --tls-key")
        return None
    if not cert or not key:
        raise TlsConfigError("--tls-cert and --tls-key go together: pass both")
    return ServerTls(cert, key, client_ca)


def tls_from_args(args: argparse.Namespace) -> ServerTls | None:
    """server_tls() of the parsed add_server_flags() arguments."""
    return server_tls(args.tls_cert, args.tls_key, args.tls_client_ca)


def channel_credentials(
    ca: str = "", cert: str = "", key: str = "", flag: str = "--world-tls"
) -> grpc.ChannelCredentials:
    """TLS channel credentials trusting `ca` (the system roots when ''), with a client
    certificate when `cert` and `key` are given (skill servers dialing a TLS world)."""
    if bool(cert) != bool(key):
        raise TlsConfigError(f"{flag}-cert and {flag}-key go together: pass both")
    return grpc.ssl_channel_credentials(
        root_certificates=read_pem(f"{flag}-ca", ca) if ca else None,
        private_key=read_pem(f"{flag}-key", key) if key else None,
        certificate_chain=read_pem(f"{flag}-cert", cert) if cert else None,
    )

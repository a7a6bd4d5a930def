"""How a client proves itself to the executive: a bearer token and TLS trust.

The token travels as gRPC call credentials (`authorization: Bearer TOKEN`). Over TLS they
ride on the TLS channel; without a CA the channel is plaintext with gRPC's *local*
credentials, which send call credentials only to a loopback peer, so a token never crosses
a network in the clear.
Environment: BTEXEC_TOKEN, BTEXEC_CA_CERT, BTEXEC_CLIENT_CERT, BTEXEC_CLIENT_KEY.
"""

from __future__ import annotations

import ipaddress
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import grpc

TOKEN_ENV = "BTEXEC_TOKEN"
CA_ENV = "BTEXEC_CA_CERT"
CERT_ENV = "BTEXEC_CLIENT_CERT"
KEY_ENV = "BTEXEC_CLIENT_KEY"

Pem = str | os.PathLike[str] | bytes


class CredentialsError(ValueError):
    """A certificate or key cannot be used; the message names it."""


def _pem(what: str, value: Pem | None) -> bytes | None:
    """PEM bytes given as bytes or as a path to a file."""
    if value is None or value == "":
        return None
    if isinstance(value, bytes):
        return value
    try:
        data = Path(value).read_bytes()
    except OSError as error:
        raise CredentialsError(f"{what} {value}: cannot read: {error.strerror}") from None
    if b"-----BEGIN " not in data:
        raise CredentialsError(f"{what} {value}: not a PEM file (no -----BEGIN line)")
    return data


@dataclass(frozen=True)
class Credentials:
    """A token and TLS material, each optional; `from_env` fills gaps from the environment."""

    token: str | None = None
    ca_cert: Pem | None = None
    client_cert: Pem | None = None
    client_key: Pem | None = None

    @classmethod
    def from_env(
        cls,
        token: str | None = None,
        ca_cert: Pem | None = None,
        client_cert: Pem | None = None,
        client_key: Pem | None = None,
    ) -> Credentials:
        env = os.environ.get
        return cls(
            token if token is not None else env(TOKEN_ENV) or None,
            ca_cert if ca_cert is not None else env(CA_ENV) or None,
            client_cert if client_cert is not None else env(CERT_ENV) or None,
            client_key if client_key is not None else env(KEY_ENV) or None,
        )

    @property
    def tls(self) -> bool:
        return bool(self.ca_cert or self.client_cert)

    def __repr__(self) -> str:  # never show the token
        token = "set" if self.token else "none"
        return f"Credentials(token={token}, ca_cert={self.ca_cert!r}, tls={self.tls})"

    def channel_credentials(self) -> grpc.ChannelCredentials | None:
        """TLS credentials (with the client certificate for mTLS), None for plaintext."""
        if not self.tls:
            return None
        cert = _pem("client certificate", self.client_cert)
        key = _pem("client key", self.client_key)
        if (cert is None) != (key is None):
            raise CredentialsError("a client certificate and its key go together: give both")
        return grpc.ssl_channel_credentials(
            root_certificates=_pem("CA certificate", self.ca_cert),
            private_key=key,
            certificate_chain=cert,
        )

    def composite(self) -> grpc.ChannelCredentials | None:
        """What to open a channel with; None means a plain insecure channel (no token)."""
        channel = self.channel_credentials()
        if not self.token:
            return channel
        if channel is None:
            channel = grpc.local_channel_credentials(grpc.LocalConnectionType.LOCAL_TCP)
        return grpc.composite_channel_credentials(
            channel, grpc.access_token_call_credentials(self.token)
        )

    def channel(self, address: str, options: Sequence[tuple[str, Any]] = ()) -> grpc.Channel:
        """A blocking channel to `address` with these credentials."""
        host = address.rpartition(":")[0].strip("[]")
        if self.token and not self.tls and not _loopback(host):
            raise CredentialsError(
                f"a token is sent only over TLS or to loopback, and {address} is neither: "
                f"give the executive's CA (ca_cert=..., env {CA_ENV})"
            )
        credentials = self.composite()
        if credentials is None:
            return grpc.insecure_channel(address, options=options)
        return grpc.secure_channel(address, credentials, options=options)


def _loopback(host: str) -> bool:
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False

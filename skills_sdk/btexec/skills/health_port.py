"""A plaintext port that serves grpc.health.v1.Health and nothing else (`--health-port`).

Why: every btexec server's main port is TLS (and, for most calls, token-checked). A
Kubernetes kubelet's native gRPC probe speaks plaintext, and probing a TLS port in
plaintext fails, so the pod is killed; the kubelet's TLS probe mode is alpha. The standard
answer is a second, health-only listener: the kubelet probes it with no certificate and no
token, while every other RPC stays on the TLS port.

The health port serves the SAME HealthServicer object as the main port, so both always
answer the same status (SERVING, NOT_SERVING once stopping, NOT_FOUND for an unknown
service name). It has no interceptors, no reflection and no other service: any other method
is UNIMPLEMENTED. Plaintext is allowed on any address (no --insecure) because it carries
only that status; its connections are kept small (a few streams, 1 KiB messages) so it is
no lever against the process.

The executive, the world and every skill server take the same two flags, which is why this
lives in the skills SDK (as btexec.skills.tls does).
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass

import grpc
from btexec.skills.tls import TlsConfigError
from grpc_health.v1 import health, health_pb2_grpc

# A Check request is a service name; Watch is a stream per probe. Generous for probes,
# small for anything else.
_OPTIONS = [
    ("grpc.so_reuseport", 0),  # a port in use fails, it is not shared silently
    ("grpc.max_receive_message_length", 1024),
    ("grpc.max_concurrent_streams", 8),
]


class HealthPortError(TlsConfigError):
    """The health port cannot be set up as asked; one line naming the flag (a TlsConfigError,
    so every server's existing start-up error path reports it)."""


@dataclass(frozen=True)
class HealthListen:
    """Where the health port binds: `host` ('' for the main --listen host) and `port`."""

    port: int
    host: str = ""

    def address(self, listen: str) -> str:
        """HOST:PORT to bind, next to the main `listen` HOST:PORT; HealthPortError when it
        would be the main port itself."""
        main_host, _, main_port = listen.rpartition(":")
        host = self.host or main_host
        if main_port.isdigit() and int(main_port) == self.port and self.port != 0:
            raise HealthPortError(
                f"--health-port {self.port}: that is the main port (--listen {listen}); the "
                "health port must be a port of its own"
            )
        return f"{host}:{self.port}"


def _port(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(f"a port is 0..65535 (0 picks a free one), got {value}")
    return value


def add_health_flags(parser: argparse.ArgumentParser, env_prefix: str) -> None:
    """--health-port and --health-address (env PREFIX_HEALTH_PORT, PREFIX_HEALTH_ADDRESS)."""
    group = parser.add_argument_group("health port (plaintext, grpc.health.v1 only)")
    port = os.environ.get(f"{env_prefix}_HEALTH_PORT", "")
    group.add_argument(
        "--health-port",
        type=_port,
        default=port or None,  # argparse applies `type` to a string default
        metavar="PORT",
        help="also serve grpc.health.v1.Health, and only it, in plaintext on this port (no "
        "certificate, no token: for Kubernetes' native gRPC probes); 0 picks a free one "
        f"(env {env_prefix}_HEALTH_PORT; default: none)",
    )
    group.add_argument(
        "--health-address",
        default=os.environ.get(f"{env_prefix}_HEALTH_ADDRESS", ""),
        metavar="HOST",
        help="the host the health port binds (env "
        f"{env_prefix}_HEALTH_ADDRESS; default: the --listen host)",
    )


def health_from_args(args: argparse.Namespace) -> HealthListen | None:
    """The HealthListen the flags ask for, None for no health port; HealthPortError for a
    --health-address without --health-port or one holding a port."""
    host = args.health_address
    if args.health_port is None:
        if host:
            raise HealthPortError("--health-address needs --health-port")
        return None
    if ":" in host and not (host.startswith("[") and host.endswith("]")):
        raise HealthPortError(
            f"--health-address {host!r}: a host only, IPv6 in brackets (the port is --health-port)"
        )
    return HealthListen(args.health_port, host)


class HealthPort:
    """The health-only server. Started after the main port (so a probe that passes means the
    main port is up), stopped after it (so probes see NOT_SERVING while it drains)."""

    def __init__(self, servicer: health.aio.HealthServicer, listen: HealthListen) -> None:
        self._servicer = servicer
        self._listen = listen
        self._server: grpc.aio.Server | None = None
        self.address = ""

    async def start(self, main_listen: str) -> str:
        """Binds and serves; returns HOST:PORT bound. HealthPortError when it cannot bind."""
        address = self._listen.address(main_listen)
        server = grpc.aio.server(options=_OPTIONS)
        health_pb2_grpc.add_HealthServicer_to_server(self._servicer, server)
        try:
            port = server.add_insecure_port(address)
        except RuntimeError as error:
            raise HealthPortError(f"--health-port: cannot listen on {address}: {error}") from None
        await server.start()
        self._server = server
        self.address = f"{address.rpartition(':')[0]}:{port}"
        return self.address

    def announce(self) -> str:
        """The line a server prints once the health port is up (no "listening on": test
        helpers and scripts wait for the main port's line)."""
        return f"health port (plaintext, grpc.health.v1 only) on {self.address}"

    async def stop(self, grace: float = 1.0) -> None:
        if self._server is not None:
            server, self._server = self._server, None
            await server.stop(grace)

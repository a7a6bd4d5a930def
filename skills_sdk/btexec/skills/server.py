"""A process serving skills: grpc.aio with SkillService, health and reflection."""

from __future__ import annotations

import asyncio
import logging
import signal
from collections.abc import Callable, Iterable
from types import TracebackType
from typing import TypedDict, Unpack

import grpc
from btexec.skills.callers import ExecutiveOnly, read_token_hashes
from btexec.skills.definition import SkillDefinition
from btexec.skills.health_port import HealthListen, HealthPort
from btexec.skills.request_decoding import RequestDecoding
from btexec.skills.service import SkillServicer
from btexec.skills.tls import ServerTls, TlsConfigError, bind
from btexec.v1 import skill_pb2, skill_pb2_grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

log = logging.getLogger(__name__)
SKILL_SERVICE = skill_pb2.DESCRIPTOR.services_by_name["SkillService"].full_name


def split_address(address: str) -> tuple[str, int]:
    """("host", port) of "host:port" ("[::1]:50052" keeps its brackets); ValueError otherwise."""
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise ValueError(f"expected HOST:PORT, got {address!r}")
    return host, int(port)


class SkillServer:
    """Serves skills on one port. `run()` is the whole life of a skill server process:
    start, print "skill server listening on HOST:PORT", serve until SIGINT/SIGTERM, stop."""

    def __init__(
        self,
        skills: Iterable[SkillDefinition],
        listen: str = "127.0.0.1:0",
        grace: float = 1.0,
        *,
        tls: ServerTls | None = None,
        insecure: bool = False,
        callers: Iterable[str] = (),
        executive_token_hashes: Iterable[bytes] = (),
        executive_token_file: str = "",
        health_port: HealthListen | None = None,
    ) -> None:
        """`tls`: serve TLS (mTLS with its client_ca); plaintext off loopback needs
        `insecure` (btexec.skills.tls). `callers`: ExecuteSkill only from client
        certificates naming one of them (btexec.skills.callers; needs mTLS).
        `executive_token_hashes`, or the file holding them (re-read on SIGHUP):
        ExecuteSkill only with a token of one of these SHA-256 digests (the executive's
        shared token; needs TLS). `health_port`: also serve the health status alone, in
        plaintext, there (btexec.skills.health_port)."""
        self._host, self._port = split_address(listen)
        self._tls, self._insecure = tls, insecure
        self._callers = tuple(callers)
        self._token_hashes = tuple(executive_token_hashes)
        self._token_file = executive_token_file
        if executive_token_file:
            self._token_hashes += read_token_hashes(executive_token_file)
        if self._callers and (tls is None or not tls.client_ca):
            raise TlsConfigError("--allow-client-subject needs mTLS: pass --tls-client-ca too")
        if self._token_hashes and tls is None:
            raise TlsConfigError("--executive-token-hash needs TLS: pass --tls-cert and --tls-key")
        self._servicer = SkillServicer(skills)
        self._grace = grace
        self._server: grpc.aio.Server | None = None
        self._health = health.aio.HealthServicer()
        self._health_port = HealthPort(self._health, health_port) if health_port else None
        self._address = ""
        # SIGHUP: re-read the executive token hashes (set once started).
        self.reload_credentials: Callable[[], None] = lambda: None

    @property
    def address(self) -> str:
        """HOST:PORT actually bound (the port is known once started)."""
        if not self._address:
            raise RuntimeError("the skill server is not started")
        return self._address

    async def start(self) -> str:
        """Binds and starts serving; returns the bound address. RuntimeError if it cannot bind."""
        # No SO_REUSEPORT: a port already in use must fail, not be shared silently.
        guard = ExecutiveOnly(self._callers, self._token_hashes, self._token_file)
        self.reload_credentials = lambda: log.warning("%s", guard.reload())
        server = grpc.aio.server(
            options=[("grpc.so_reuseport", 0)],
            interceptors=[
                *([guard] if self._callers or self._token_hashes else []),
                RequestDecoding(),
            ],
        )
        skill_pb2_grpc.add_SkillServiceServicer_to_server(self._servicer, server)
        health_pb2_grpc.add_HealthServicer_to_server(self._health, server)
        reflection.enable_server_reflection(
            (
                SKILL_SERVICE,
                health_pb2.DESCRIPTOR.services_by_name["Health"].full_name,
                reflection.SERVICE_NAME,
            ),
            server,
        )
        listen = f"{self._host}:{self._port}"
        try:
            port = bind(server, listen, self._tls, self._insecure)
        except RuntimeError as error:
            raise RuntimeError(f"cannot listen on {listen}: {error}") from None
        await server.start()
        for service in ("", SKILL_SERVICE):
            await self._health.set(service, health_pb2.HealthCheckResponse.SERVING)
        self._server = server
        self._address = f"{self._host}:{port}"
        if self._health_port is not None:
            await self._health_port.start(listen)
        return self._address

    @property
    def health_address(self) -> str:
        """HOST:PORT of the health-only port ('' without one)."""
        return self._health_port.address if self._health_port is not None else ""

    async def stop(self, grace: float | None = None) -> None:
        """Stops serving: health turns NOT_SERVING, calls in flight get `grace` seconds to
        end, then their skills are cancelled and the callers get UNAVAILABLE."""
        if self._server is None:
            return
        server, self._server = self._server, None
        await self._health.enter_graceful_shutdown()
        runs = self._servicer.runs
        runs.stopping = True
        await runs.wait_idle(self._grace if grace is None else grace)
        runs.cancel_all()
        await server.stop(1.0)
        if self._health_port is not None:  # last: probes see NOT_SERVING while it drains
            await self._health_port.stop()

    async def run(self) -> None:
        """Serves until SIGINT or SIGTERM, then stops cleanly."""
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        signals = (signal.SIGINT, signal.SIGTERM)
        for sig in signals:
            loop.add_signal_handler(sig, stop.set)
        loop.add_signal_handler(signal.SIGHUP, lambda: self.reload_credentials())
        try:
            address = await self.start()
            if self._health_port is not None:
                print(self._health_port.announce(), flush=True)
            print(f"skill server listening on {address}", flush=True)
            await stop.wait()
        finally:
            for sig in (*signals, signal.SIGHUP):
                loop.remove_signal_handler(sig)
            await self.stop()

    async def __aenter__(self) -> SkillServer:
        await self.start()
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        await self.stop()


class ServerOptions(TypedDict, total=False):
    """SkillServer's keyword options, which serve() passes on unchanged (SkillServer's
    docstring says what each means)."""

    tls: ServerTls | None
    insecure: bool
    callers: Iterable[str]
    executive_token_hashes: Iterable[bytes]
    executive_token_file: str
    health_port: HealthListen | None


def serve(
    skills: Iterable[SkillDefinition],
    listen: str = "127.0.0.1:0",
    **options: Unpack[ServerOptions],
) -> None:
    """Runs a skill server in this process until SIGINT/SIGTERM (blocks)."""
    asyncio.run(SkillServer(skills, listen, **options).run())

"""`python -m btexec.world --listen HOST:PORT --seed N`: the world as its own process.

Prints `world listening on HOST:PORT` once ready; stops cleanly on SIGINT or SIGTERM.
Serves WorldService, gRPC health and (when grpcio-reflection is installed) reflection.
TLS as every btexec server (--tls-cert, --tls-key, --tls-client-ca; btexec.skills.tls):
plaintext off loopback refuses to start without --insecure. `--health-port PORT` also
serves the health status alone, in plaintext, on a port of its own (btexec.skills.health_port:
for Kubernetes' native gRPC probes). `--tokens FILE` (env BTEXEC_WORLD_TOKENS) requires a
bearer token of a role fit for each call (btexec.world.security), re-read on SIGHUP.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import signal
import sys

import grpc
from btexec.skills.health_port import HealthPort, add_health_flags, health_from_args
from btexec.skills.request_decoding import RequestDecoding
from btexec.skills.tls import (
    TlsConfigError,
    add_server_flags,
    bind,
    check_plaintext,
    tls_from_args,
)
from btexec.skills.tokens import TokenFileError, load_tokens
from btexec.world.security import add_token_flags, gate_from_args
from btexec.world.service import serve_world
from grpc_health.v1 import health, health_pb2, health_pb2_grpc


def _parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m btexec.world", description=__doc__)
    parser.add_argument("--listen", default="127.0.0.1:50061", help="HOST:PORT (port 0: any)")
    parser.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    parser.add_argument(
        "--realtime-factor",
        type=float,
        default=0.0,
        help="pace motions to this multiple of real time (default 0: as fast as possible)",
    )
    add_server_flags(parser, env_prefix="BTEXEC_WORLD")
    add_health_flags(parser, env_prefix="BTEXEC_WORLD")
    add_token_flags(parser)
    args = parser.parse_args(argv)
    if ":" not in args.listen:
        parser.error(f"--listen must be HOST:PORT, got {args.listen!r}")
    if args.seed < 0:
        parser.error(f"--seed must be >= 0, got {args.seed}")
    if args.realtime_factor < 0:
        parser.error(f"--realtime-factor must be >= 0, got {args.realtime_factor}")
    try:
        args.tls = tls_from_args(args)
        if args.tls is None:
            check_plaintext(args.listen, args.insecure)
        args.health = health_from_args(args)
        if args.health is not None:
            args.health.address(args.listen)  # not the main port
        args.gate = gate_from_args(args)
    except (TlsConfigError, TokenFileError) as error:
        # Before the world starts: a refusal costs nothing.
        print(f"python -m btexec.world: {error}", file=sys.stderr)
        sys.exit(2)
    return args


async def _serve(args: argparse.Namespace) -> None:
    gate = args.gate
    interceptors: list[grpc.aio.ServerInterceptor] = [] if gate is None else [gate]
    server = grpc.aio.server(interceptors=[*interceptors, RequestDecoding()])
    try:  # bad certificate files are found here, before the world starts
        port = bind(server, args.listen, args.tls, args.insecure)
    except TlsConfigError as error:
        print(f"python -m btexec.world: {error}", file=sys.stderr)
        sys.exit(2)
    handle = await serve_world(server, args.seed, args.realtime_factor)
    health_servicer = health.aio.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    names = [handle.service_name, health.SERVICE_NAME]
    with contextlib.suppress(ImportError):
        from grpc_reflection.v1alpha import reflection

        reflection.enable_server_reflection([*names, reflection.SERVICE_NAME], server)
    host = args.listen.rsplit(":", 1)[0]
    if port == 0:
        sys.exit(f"cannot listen on {args.listen}")
    await server.start()
    for name in ("", handle.service_name):
        await health_servicer.set(name, health_pb2.HealthCheckResponse.SERVING)
    health_port = HealthPort(health_servicer, args.health) if args.health else None
    if health_port is not None:
        try:
            await health_port.start(args.listen)
        except TlsConfigError as error:
            await server.stop(0)
            await handle.close()
            print(f"python -m btexec.world: {error}", file=sys.stderr)
            sys.exit(2)
        print(health_port.announce(), flush=True)
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    loop.add_signal_handler(signal.SIGHUP, _reload_tokens, args)
    print(f"world listening on {host}:{port}", flush=True)
    await stop.wait()
    await health_servicer.enter_graceful_shutdown()  # both ports: NOT_SERVING
    await server.stop(grace=1.0)
    if health_port is not None:  # after the main port: probes see it drain
        await health_port.stop()
    await handle.close()


def _reload_tokens(args: argparse.Namespace) -> None:
    """SIGHUP: the token file again (revoking or adding a principal); a bad file keeps the
    tokens in force."""
    log = logging.getLogger("btexec.world")
    if args.gate is None:
        log.warning("SIGHUP: no --tokens file to reload")
        return
    try:
        table = load_tokens(args.tokens)
    except TokenFileError as error:
        log.error("SIGHUP: kept the previous tokens: %s", error)
        return
    args.gate.replace(table)
    log.warning("SIGHUP: tokens reloaded, %d principals from %s", len(table), table.path)


def main(argv: list[str] | None = None) -> None:
    asyncio.run(_serve(_parse(argv)))


if __name__ == "__main__":
    main()

"""`btexec health`: ask the executive's gRPC health service whether it is serving.

Prints the status (SERVING, NOT_SERVING, ...) and exits 0 only for SERVING, so
it serves as a container HEALTHCHECK and in scripts. --service asks about one
service (e.g. btexec.v1.ExecutiveService); the default is the whole server.
--detail also prints the executive's diagnostics: its event-loop lag (the largest since
start, the part the executive itself caused, and the latest), the operations it holds, open
watchers and resident memory.
"""

from __future__ import annotations

import argparse

import grpc
from btexec.client.cli._common import (
    EXIT_FAILED,
    EXIT_OK,
    EXIT_UNREACHABLE,
    CommandError,
    add_command,
    open_channel,
    rpc_message,
)
from btexec.v1 import diagnostics_pb2, diagnostics_pb2_grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = add_command(sub, "health", "check that the executive serves", __doc__ or "", handle)
    parser.add_argument("--service", default="", help="one service's full name (default: all)")
    parser.add_argument(
        "--timeout", type=float, default=3.0, help="seconds to wait (default %(default)s)"
    )
    parser.add_argument(
        "--detail", action="store_true", help="also print loop lag, operations and memory"
    )


def handle(args: argparse.Namespace) -> int:
    with open_channel(args.address) as channel:
        stub = health_pb2_grpc.HealthStub(channel)
        try:
            response = stub.Check(
                health_pb2.HealthCheckRequest(service=args.service), timeout=args.timeout
            )
        except grpc.RpcError as error:
            if error.code() == grpc.StatusCode.NOT_FOUND:
                raise CommandError(
                    f"the executive at {args.address} has no service {args.service!r}",
                    EXIT_FAILED,
                ) from None
            raise CommandError(rpc_message(error, args.address), EXIT_UNREACHABLE) from None
        detail = _diagnostics(channel, args) if args.detail else ""
    status = health_pb2.HealthCheckResponse.ServingStatus.Name(response.status)
    print(status)
    if detail:
        print(detail)
    return EXIT_OK if response.status == health_pb2.HealthCheckResponse.SERVING else EXIT_FAILED


def _diagnostics(channel: grpc.Channel, args: argparse.Namespace) -> str:
    stub = diagnostics_pb2_grpc.DiagnosticsServiceStub(channel)
    try:
        answer = stub.GetDiagnostics(diagnostics_pb2.GetDiagnosticsRequest(), timeout=args.timeout)
    except grpc.RpcError as error:
        raise CommandError(rpc_message(error, args.address), EXIT_UNREACHABLE) from None
    lag_max = answer.loop_lag_max.ToNanoseconds() / 1e6
    lag_last = answer.loop_lag_last.ToNanoseconds() / 1e6
    hold_max = answer.loop_hold_max.ToNanoseconds() / 1e6
    since = answer.loop_lag_since.ToDatetime().strftime("%Y-%m-%d %H:%M:%S UTC")
    return "\n".join(
        [
            f"loop lag: max {lag_max:.1f} ms (held by the executive {hold_max:.1f} ms) "
            f"since {since}, last {lag_last:.1f} ms",
            f"operations: {answer.operations_in_memory} in memory, {answer.live_operations} live",
            f"watchers: {answer.watchers}",
            f"memory: {answer.rss_bytes / 2**20:.0f} MiB resident",
        ]
    )

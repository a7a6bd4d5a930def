"""`btexec cancel OP`: cancel a running or suspended operation, in-flight skill calls included.

Waits (up to --timeout seconds) until the operation has ended CANCELED, then
prints its state; --no-wait returns as soon as the executive accepted.
"""

from __future__ import annotations

import argparse

import grpc
from btexec.client.cli._common import (
    CALL_TIMEOUT,
    EXIT_OK,
    EXIT_UNREACHABLE,
    CommandError,
    add_command,
    connected,
    metadata,
    operation_name,
    operation_state_name,
    refusal,
)
from btexec.v1 import executive_pb2 as ex
from google.protobuf import duration_pb2


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = add_command(
        sub, "cancel", "cancel an operation", __doc__ or "", handle, operation=True
    )
    parser.add_argument("--no-wait", action="store_true", help="do not wait for it to end")
    parser.add_argument(
        "--timeout", type=float, default=10.0, help="seconds to wait (default %(default)s)"
    )


def handle(args: argparse.Namespace) -> int:
    name = operation_name(args.operation)
    with connected(args.address) as client:
        with refusal(
            grpc.StatusCode.FAILED_PRECONDITION,
            grpc.StatusCode.NOT_FOUND,
            say=lambda details: f"cannot cancel {name}: {details}",
        ):
            operation = client.executive.CancelOperation(
                ex.CancelOperationRequest(name=name), timeout=CALL_TIMEOUT
            )
        if not args.no_wait and not operation.done:
            seconds = max(args.timeout, 0.0)
            request = ex.WaitOperationRequest(
                name=name,
                timeout=duration_pb2.Duration(nanos=int(seconds % 1 * 1e9), seconds=int(seconds)),
            )
            operation = client.executive.WaitOperation(request, timeout=seconds + CALL_TIMEOUT)
    state = operation_state_name(metadata(operation).state)
    print(f"{name} {state}")
    if not args.no_wait and not operation.done:
        raise CommandError(f"{name} is still {state} after {args.timeout:g} s", EXIT_UNREACHABLE)
    return EXIT_OK

"""One place that turns interpreter errors into gRPC status codes."""

from __future__ import annotations

from typing import Any, NoReturn

import grpc
from btexec.server.operations import ErrorKind, OperationError

CODES = {
    ErrorKind.INVALID: grpc.StatusCode.INVALID_ARGUMENT,
    ErrorKind.NOT_FOUND: grpc.StatusCode.NOT_FOUND,
    ErrorKind.PRECONDITION: grpc.StatusCode.FAILED_PRECONDITION,
}


async def abort(context: grpc.aio.ServicerContext[Any, Any], error: OperationError) -> NoReturn:
    await context.abort(CODES[error.kind], error.message)
    raise AssertionError("unreachable")


def operation_id(name: str, field: str = "name") -> str:
    """'operations/abc' -> 'abc'; a bare id is accepted too."""
    if not name:
        raise OperationError(ErrorKind.INVALID, f"{field} is empty; expected operations/{{id}}")
    return name.removeprefix("operations/")

"""One place that turns interpreter errors into gRPC status codes."""

from __future__ import annotations

import functools
from collections.abc import Awaitable, Callable
from typing import Any, NoReturn, TypeVar

import grpc
from btexec.server import durations
from btexec.server.names import MAX_NAME_CHARS, too_long
from btexec.server.operations import ErrorKind, OperationError
from btexec.server.operations import store_read as store_read  # the services' record reads
from google.protobuf import duration_pb2

CODES = {
    ErrorKind.INVALID: grpc.StatusCode.INVALID_ARGUMENT,
    ErrorKind.NOT_FOUND: grpc.StatusCode.NOT_FOUND,
    ErrorKind.PRECONDITION: grpc.StatusCode.FAILED_PRECONDITION,
    ErrorKind.UNAVAILABLE: grpc.StatusCode.UNAVAILABLE,
    ErrorKind.EXHAUSTED: grpc.StatusCode.RESOURCE_EXHAUSTED,
    ErrorKind.DENIED: grpc.StatusCode.PERMISSION_DENIED,
    ErrorKind.DATA_LOSS: grpc.StatusCode.DATA_LOSS,
}

T = TypeVar("T")
S = TypeVar("S")
Q = TypeVar("Q")
R = TypeVar("R")
Context = grpc.aio.ServicerContext[Any, Any]


def translated(
    handler: Callable[[S, Q, Context], Awaitable[R]],
) -> Callable[[S, Q, Context], Awaitable[R]]:
    """A unary handler whose OperationError becomes its status code (one place for all RPCs)."""

    @functools.wraps(handler)
    async def run(self: S, request: Q, context: Context) -> R:
        try:
            return await handler(self, request, context)
        except OperationError as error:
            await abort(context, error)

    return run


async def abort(context: Context, error: OperationError) -> NoReturn:
    await abort_code(context, CODES[error.kind], error.message)


async def abort_code(context: Context, code: grpc.StatusCode, message: str) -> NoReturn:
    """Ends the call with `code` and `message`; for the services that answer a code directly
    (the registries: ALREADY_EXISTS has no ErrorKind). context.abort raises; never returns."""
    await context.abort(code, message)
    raise AssertionError("ServicerContext.abort returned")


def short(value: str, field: str, limit: int = MAX_NAME_CHARS) -> str:
    """The value when it is at most `limit` characters (btexec.server.names); otherwise
    INVALID_ARGUMENT naming the limit, before any lookup could quote it back."""
    problem = too_long(value, field, limit)
    if problem is not None:
        raise OperationError(ErrorKind.INVALID, problem)
    return value


def operation_id(name: str, field: str = "name") -> str:
    """'operations/abc' -> 'abc'; a bare id is accepted too."""
    if not name:
        raise OperationError(ErrorKind.INVALID, f"{field} is empty; expected operations/{{id}}")
    return short(name, field).removeprefix("operations/")


def blackboard_key(key: str, field: str = "key") -> str:
    """A key a request names: not empty, at most MAX_NAME_CHARS characters."""
    if not key:
        raise OperationError(ErrorKind.INVALID, f"{field} is empty")
    return short(key, field)


def request_timeout(duration: duration_pb2.Duration, field: str = "timeout") -> float:
    """A request's timeout in seconds (btexec.server.durations: range, signs, at most 30 days)."""
    try:
        return durations.timeout(duration, field)
    except durations.DurationError as error:
        raise OperationError(ErrorKind.INVALID, str(error)) from None

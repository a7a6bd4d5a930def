"""The client's errors: each says what went wrong and where, in words a person can act on."""

from __future__ import annotations

from typing import TYPE_CHECKING

import grpc

if TYPE_CHECKING:
    from btexec.client.operation import Operation
    from btexec.v1 import executive_pb2


class BtexecError(Exception):
    """The base of every error this client raises on purpose."""


class RequestRejected(BtexecError):
    """The executive answered a call with an error status."""

    def __init__(self, rpc: str, code: grpc.StatusCode, details: str) -> None:
        super().__init__(f"{rpc}: {code.name}: {details}")
        self.rpc = rpc
        self.code = code
        self.details = details


class InvalidRequest(RequestRejected, ValueError):
    """INVALID_ARGUMENT: a bad tree, expression or value (the message names it).

    The client raises it itself, without sending, for what every executive refuses
    (e.g. a tree deeper than protobuf decodes): see `before_sending`."""

    @classmethod
    def before_sending(cls, details: str, rpc: str = "CreateOperation") -> InvalidRequest:
        """The error the executive would answer, raised by the client: nothing was sent."""
        error = cls(rpc, grpc.StatusCode.INVALID_ARGUMENT, details)
        error.args = (f"{rpc} (not sent): {details}",)
        return error


class NotFound(RequestRejected, LookupError):
    """NOT_FOUND: an unknown operation, blackboard key or skill."""


class WrongState(RequestRejected):
    """FAILED_PRECONDITION: the call does not fit the operation's state."""


class ExecutiveUnavailable(RequestRejected, ConnectionError):
    """UNAVAILABLE: the executive cannot be reached."""


class Timeout(BtexecError, TimeoutError):
    """A wait ran past its timeout."""


class NoOperation(BtexecError, LookupError):
    """The executive object has not run anything yet."""


class ExecutionError(BtexecError):
    """An execution ended without success."""

    def __init__(self, message: str, operation: Operation) -> None:
        super().__init__(message)
        self.operation = operation


class ExecutionFailed(ExecutionError):
    """An execution failed; ``failure`` names the node where it failed and why."""

    def __init__(
        self, message: str, operation: Operation, failure: executive_pb2.NodeFailure | None
    ) -> None:
        super().__init__(message, operation)
        self.failure = failure


class ExecutionCanceled(ExecutionError):
    """An execution was canceled before it ended."""


_BY_CODE: dict[grpc.StatusCode, type[RequestRejected]] = {
    grpc.StatusCode.INVALID_ARGUMENT: InvalidRequest,
    grpc.StatusCode.NOT_FOUND: NotFound,
    grpc.StatusCode.FAILED_PRECONDITION: WrongState,
    grpc.StatusCode.UNAVAILABLE: ExecutiveUnavailable,
}


def rejected(rpc: str, error: grpc.RpcError) -> BtexecError:
    """The client error for a failed call (DEADLINE_EXCEEDED becomes Timeout)."""
    code = error.code()
    details = error.details() or ""
    if code == grpc.StatusCode.DEADLINE_EXCEEDED:
        return Timeout(f"{rpc}: no answer in time: {details}".rstrip(": "))
    return _BY_CODE.get(code, RequestRejected)(rpc, code, details)

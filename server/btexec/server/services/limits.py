"""Request sizes the executive accepts, checked before protobuf parses a byte.

A CreateOperation request is at most --max-tree-bytes; a blackboard value at most
MAX_VALUE_BYTES. The gRPC server refuses anything larger than the largest of these plus
an envelope before reading it (RESOURCE_EXHAUSTED "Received message larger than max").
A CreateOperation request between its limit and that bound is measured by
`RequestSizeLimit` as bytes, before decoding (decoding and measuring a 2 MB tree took
30 and 55 ms on the event loop), and refused with INVALID_ARGUMENT naming the limit and
its flag.
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING, Any, TypeVar, cast

import grpc
from btexec.skills.request_decoding import Undecodable, rebuilt

ENVELOPE_BYTES = 64 * 1024  # a request's own fields around its tree or value
CREATE_OPERATION = "/btexec.v1.ExecutiveService/CreateOperation"

Req = TypeVar("Req")
Resp = TypeVar("Resp")
if TYPE_CHECKING:  # grpc's classes are generic only in the stubs
    Handler = grpc.RpcMethodHandler[Any, Any]


def max_receive_bytes(max_tree_bytes: int, max_value_bytes: int) -> int:
    """The gRPC server's max_receive_message_length for these limits."""
    return max(max_tree_bytes, max_value_bytes) + ENVELOPE_BYTES


def tree_bytes_message(size: int, limit: int) -> str:
    return (
        f"CreateOperation request is {size} bytes; the executive's limit is {limit} "
        "(--max-tree-bytes)"
    )


class RequestSizeLimit(grpc.aio.ServerInterceptor):
    """CreateOperation's bytes are measured before RequestDecoding's deserializer sees
    them (so this interceptor comes first); a request too large becomes an `Undecodable`,
    which RequestDecoding's handler refuses with INVALID_ARGUMENT."""

    def __init__(self, max_tree_bytes: int) -> None:
        self.max_tree_bytes = max_tree_bytes
        self._wrapped: tuple[Handler, Handler] | None = None  # (original, measuring)

    def _measuring(self, handler: Handler) -> Handler:
        parse = handler.request_deserializer
        limit = self.max_tree_bytes

        def measured(data: bytes) -> Any:
            if len(data) > limit:
                return Undecodable(tree_bytes_message(len(data), limit))
            return parse(data) if parse is not None else data

        return rebuilt(handler, measured)

    async def intercept_service(
        self,
        continuation: Callable[
            [grpc.HandlerCallDetails], Awaitable[grpc.RpcMethodHandler[Req, Resp] | None]
        ],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> grpc.RpcMethodHandler[Req, Resp] | None:
        handler = await continuation(handler_call_details)
        if handler is None or handler_call_details.method != CREATE_OPERATION:
            return handler
        if self._wrapped is None or self._wrapped[0] is not handler:
            self._wrapped = (handler, self._measuring(handler))
        return cast("grpc.RpcMethodHandler[Req, Resp]", self._wrapped[1])

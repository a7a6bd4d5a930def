"""Requests that do not decode get INVALID_ARGUMENT, on every btexec server.

grpc.aio decodes a request before the servicer sees it; when protobuf refuses the
bytes (truncated, corrupt, bad UTF-8, nested deeper than protobuf's limit of 100
messages) grpc answers UNKNOWN "Unexpected DecodeError" and logs an ERROR with a
traceback: the caller learns nothing and the operator sees a crash that was not one.
`RequestDecoding` is a server interceptor that gives each handler a deserializer
that cannot raise: a request it cannot decode reaches the handler as `Undecodable`,
which aborts with INVALID_ARGUMENT "request is not a valid btexec.v1.X: <reason>"
and logs one WARNING line. It also bounds every status message it sees (`bounded`)
so no error can grow past gRPC's metadata limit.

Used by the executive (every service on its port, the world included), skill servers
built with this SDK, and the standalone world server: pass
`interceptors=[RequestDecoding()]` to `grpc.aio.server`. Async handlers (all of btexec's)
and sync unary ones are covered; a sync streaming handler keeps grpc's own decoding.
"""

from __future__ import annotations

import asyncio
import inspect
import logging
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, TypeVar, cast

import grpc
from btexec.skills.quoting import LONGEST_DETAILS, bounded

log = logging.getLogger(__name__)

PROTOBUF_DEPTH_LIMIT = 100
"""Messages protobuf decodes inside each other (its default; not configurable in upb)."""

_REASONS = {
    "MaxDepth": f"its messages nest deeper than {PROTOBUF_DEPTH_LIMIT} levels, protobuf's "
    "decoding limit",
    "UTF-8": "a string field is not valid UTF-8",
    "corrupt": "the bytes are not protobuf wire format (truncated or corrupt)",
}

Req = TypeVar("Req")
Resp = TypeVar("Resp")
if TYPE_CHECKING:  # grpc's classes are generic only in the stubs
    Context = grpc.aio.ServicerContext[Any, Any]
    Handler = grpc.RpcMethodHandler[Any, Any]


@dataclass(frozen=True)
class Undecodable:
    """What a request that protobuf refused becomes: the message for its caller."""

    message: str


def reason(error: Exception) -> str:
    """What is wrong with the bytes, in words (upb's own words after the type name)."""
    text = str(error)
    for marker, words in _REASONS.items():
        if marker in text:
            return words
    detail = text.rsplit(": ", 1)[-1] if ": " in text else text
    return detail or type(error).__name__


_DEPTH_HINTS = {
    "btexec.v1.CreateOperationRequest": " (a tree level takes 2 of them, a SubTree, Selector "
    "or Fallback level 3: trees of at most 47 and 31 such levels decode)",
}


def _decoder(deserialize: Callable[[bytes], Any], type_name: str) -> Callable[[bytes], Any]:
    def decode(data: bytes) -> Any:
        try:
            return deserialize(data)
        except Exception as error:  # any refusal of the bytes is the caller's to hear
            why = reason(error)
            if why == _REASONS["MaxDepth"]:
                why += _DEPTH_HINTS.get(type_name, "")
            return Undecodable(f"request is not a valid {type_name}: {why}")

    return decode


def _type_name(deserialize: Callable[[bytes], Any]) -> str:
    """btexec.v1.GetOperationRequest for a generated FromString, else "request message"."""
    owner = getattr(deserialize, "__self__", None)
    descriptor = getattr(owner, "DESCRIPTOR", None)
    return str(getattr(descriptor, "full_name", "request message"))


class _Bounded:
    """The servicer context, with status messages bounded and undecodable reads refused."""

    def __init__(self, context: Context) -> None:
        self._context = context

    def __getattr__(self, name: str) -> Any:
        return getattr(self._context, name)

    async def abort(self, code: grpc.StatusCode, details: str = "", *args: Any) -> None:
        await self._context.abort(code, bounded(details), *args)

    async def abort_with_status(self, status: grpc.Status) -> None:
        replace = getattr(status, "_replace", None)  # grpc_status's statuses are namedtuples
        if replace is not None and len(status.details or "") > LONGEST_DETAILS:
            status = replace(details=bounded(status.details))
        await self._context.abort_with_status(status)

    def set_details(self, details: str) -> None:
        self._context.set_details(bounded(details))

    async def read(self) -> Any:
        request = await self._context.read()
        return await _checked(request, self)

    async def refuse(self, request: Undecodable) -> None:
        log.warning("refused a request: %s", request.message)
        await self._context.abort(grpc.StatusCode.INVALID_ARGUMENT, request.message)


async def _checked(request: Any, context: _Bounded) -> Any:
    if isinstance(request, Undecodable):
        await context.refuse(request)
    return request


async def _requests(iterator: AsyncIterator[Any], context: _Bounded) -> AsyncIterator[Any]:
    async for request in iterator:
        yield await _checked(request, context)


def _wrap_unary_request(
    behavior: Callable[..., Any], response_streaming: bool
) -> Callable[..., Any] | None:
    """A unary-request behavior that refuses an Undecodable request before running."""
    if inspect.isasyncgenfunction(behavior):

        async def stream(request: Any, context: Context) -> AsyncIterator[Any]:
            bounded_context = _Bounded(context)
            await _checked(request, bounded_context)
            async for response in behavior(request, bounded_context):
                yield response

        return stream
    if inspect.iscoroutinefunction(behavior):

        async def unary(request: Any, context: Context) -> Any:
            bounded_context = _Bounded(context)
            await _checked(request, bounded_context)
            return await behavior(request, bounded_context)

        return unary
    if not response_streaming:  # a sync method (e.g. grpc health's unimplemented List)

        async def in_thread(request: Any, context: Context) -> Any:
            bounded_context = _Bounded(context)
            await _checked(request, bounded_context)
            try:
                return await asyncio.to_thread(behavior, request, bounded_context)
            except NotImplementedError:  # a generated base method: UNIMPLEMENTED, not a crash
                await context.abort(grpc.StatusCode.UNIMPLEMENTED, "method not implemented")

        return in_thread
    return None


def _wrap_stream_request(behavior: Callable[..., Any]) -> Callable[..., Any] | None:
    """A streaming-request behavior whose request iterator refuses an Undecodable message."""
    if inspect.isasyncgenfunction(behavior):

        async def stream(requests: AsyncIterator[Any], context: Context) -> AsyncIterator[Any]:
            bounded_context = _Bounded(context)
            async for response in behavior(_requests(requests, bounded_context), bounded_context):
                yield response

        return stream
    if inspect.iscoroutinefunction(behavior):

        async def unary(requests: AsyncIterator[Any], context: Context) -> Any:
            bounded_context = _Bounded(context)
            return await behavior(_requests(requests, bounded_context), bounded_context)

        return unary
    return None


def checked(handler: Handler) -> Handler:
    """The handler with a deserializer that cannot raise and a behavior that refuses what it
    could not decode; unchanged when it takes raw bytes or its behavior is not async."""
    deserialize = handler.request_deserializer
    if deserialize is None:
        return handler
    if handler.request_streaming:
        field = "stream_stream" if handler.response_streaming else "stream_unary"
        behavior = _wrap_stream_request(getattr(handler, field))
    else:
        field = "unary_stream" if handler.response_streaming else "unary_unary"
        behavior = _wrap_unary_request(getattr(handler, field), handler.response_streaming)
    if behavior is None:
        return handler
    decode = _decoder(deserialize, _type_name(deserialize))
    return rebuilt(handler, decode, behavior)


_MAKERS = {  # (request_streaming, response_streaming): grpc's constructor of that kind
    (False, False): grpc.unary_unary_rpc_method_handler,
    (False, True): grpc.unary_stream_rpc_method_handler,
    (True, False): grpc.stream_unary_rpc_method_handler,
    (True, True): grpc.stream_stream_rpc_method_handler,
}


def rebuilt(
    handler: Handler,
    request_deserializer: Callable[[bytes], Any] | None,
    behavior: Callable[..., Any] | None = None,
) -> Handler:
    """`handler` with another request deserializer (and behavior, if given), made by grpc's
    public constructors: the same namedtuple its `_replace` would give, which the type
    stubs do not know (RpcMethodHandler is abstract there)."""
    streams = (handler.request_streaming, handler.response_streaming)
    if behavior is None:
        behavior = getattr(handler, _BEHAVIORS[streams])
    return _MAKERS[streams](
        behavior,
        request_deserializer=request_deserializer,
        response_serializer=handler.response_serializer,
    )


_BEHAVIORS = {
    (False, False): "unary_unary",
    (False, True): "unary_stream",
    (True, False): "stream_unary",
    (True, True): "stream_stream",
}


class RequestDecoding(grpc.aio.ServerInterceptor):
    """Every method's requests decoded by `checked` (see the module docstring)."""

    def __init__(self) -> None:
        self._checked: dict[str, tuple[Handler, Handler]] = {}  # method: (original, checked)

    async def intercept_service(
        self,
        continuation: Callable[
            [grpc.HandlerCallDetails], Awaitable[grpc.RpcMethodHandler[Req, Resp] | None]
        ],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> grpc.RpcMethodHandler[Req, Resp] | None:
        handler = await continuation(handler_call_details)
        if handler is None:
            return None
        method = handler_call_details.method
        known = self._checked.get(method)
        if known is None or known[0] is not handler:
            known = self._checked[method] = (handler, checked(handler))
        return cast("grpc.RpcMethodHandler[Req, Resp]", known[1])

"""The audit: every call that is not a read, accepted or refused, kept in the record.

`AuditInterceptor` is the outermost server interceptor, so it sees the calls the token
check (interceptor.py), the size limit and decoding refuse as well as those the handlers
answer. Reads (what the role table gives viewers, health, and ListAuditEntries itself)
are not recorded. An entry names the principal the token gave (or "unauthenticated"; ""
without tokens), its role, the RPC, the operation it named or created, and the outcome:
OK or the status code and message. Never a token or a request's contents.

Entries go to the store through its writer, batched (`AuditLog`, FLUSH_DELAY): a call
never waits for the disk. Retention: the store's own bound (memory.py: MAX_AUDIT_ENTRIES; sqlite.py:
AUDIT_KEEP) and, with --keep-for, entries older than that are dropped too.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import TYPE_CHECKING, Any, TypeVar, cast

import grpc
from btexec.server.security.interceptor import caller_identity
from btexec.server.security.roles import OPEN, VIEWER, role_for
from btexec.server.store.base import AuditRecord, Store
from btexec.server.store.writer import StoreWriter
from google.protobuf import descriptor_pool, message_factory
from google.protobuf.message import DecodeError, Message

log = logging.getLogger(__name__)

LIST_AUDIT = "/btexec.v1.AuditService/ListAuditEntries"
READS = frozenset({LIST_AUDIT})
"""Methods outside the viewer's set that are reads all the same (not recorded)."""
MAX_TEXT = 500  # characters of a method name or status message kept
MAX_PARSED_REQUEST = 64 * 1024  # a refused call's raw request is read for its name below this
PRUNE_SECONDS = 60.0  # how often age-based retention runs while entries arrive
FLUSH_DELAY = 0.02
"""Entries wait this long to be written together: a commit per call cost a stub RPC ~0.25 ms
of its ~0.35 ms (bench/audit_overhead.py). A crash loses at most this much of the audit."""
OPERATION_FIELDS = ("name", "operation")

Req = TypeVar("Req")
Resp = TypeVar("Resp")
if TYPE_CHECKING:
    Handler = grpc.RpcMethodHandler[Req, Resp]


def audited(method: str) -> bool:
    """True for the calls the audit records: everything but reads and the open health."""
    return role_for(method) not in (OPEN, VIEWER) and method not in READS


class AuditLog:
    """Entries queued on the loop, written in batches by the store's writer."""

    def __init__(self, writer: StoreWriter, keep_seconds: float = 0.0) -> None:
        self._writer = writer
        self._keep_seconds = keep_seconds
        self._pending: list[AuditRecord] = []
        self._last_prune = 0.0

    def add(self, entry: AuditRecord) -> None:
        self._pending.append(entry)
        if len(self._pending) == 1:  # one write, soon, takes every entry added until then
            asyncio.get_running_loop().call_later(FLUSH_DELAY, self.flush_soon)
        if self._keep_seconds and entry.time - self._last_prune >= PRUNE_SECONDS:
            self._last_prune = entry.time
            self._writer.call(Store.prune_audit, self._keep_seconds)

    def flush_soon(self) -> None:
        """Queue the pending entries now (before the writer closes, or a read)."""
        entries, self._pending = self._pending, []
        if entries:
            self._writer.call(Store.append_audit, entries)

    async def drain(self) -> None:
        """Until every entry added so far is in the store (for a read that must see them)."""
        self.flush_soon()
        await self._writer.drain()


@functools.lru_cache(maxsize=256)
def _request_class(method: str) -> type[Message] | None:
    """The request message of '/package.Service/Method', when the default pool knows it."""
    try:
        found = descriptor_pool.Default().FindMethodByName(method.strip("/").replace("/", "."))
    except KeyError:
        return None
    return message_factory.GetMessageClass(found.input_type)


def _operation_of(method: str, message: Any) -> str:
    """'operations/{id}' that a request or response names, '' when none."""
    if isinstance(message, bytes):  # a call refused before decoding: read it if small
        cls = _request_class(method)
        if cls is None or len(message) > MAX_PARSED_REQUEST:
            return ""
        try:
            message = cls.FromString(message)
        except DecodeError:
            return ""
    if not isinstance(message, Message):
        return ""
    for field in OPERATION_FIELDS:
        if field in message.DESCRIPTOR.fields_by_name:
            value = getattr(message, field)
            if isinstance(value, str) and value:
                value = value[:MAX_TEXT]
                return value if value.startswith("operations/") else f"operations/{value}"
    return ""


class AuditInterceptor(grpc.aio.ServerInterceptor):
    """Records the outcome of every audited call (first in the server's interceptors)."""

    def __init__(self, audit: AuditLog) -> None:
        self._audit = audit

    async def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], Awaitable[Handler[Req, Resp] | None]],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> Handler[Req, Resp] | None:
        method = handler_call_details.method
        handler = await continuation(handler_call_details)
        if handler is None or not audited(method):
            return handler
        found: Any = handler  # grpc's handler is a namedtuple; the stubs do not say so
        if found.unary_unary is not None:
            return cast(
                "Handler[Req, Resp]",
                found._replace(unary_unary=self._unary(method, found.unary_unary)),
            )
        if found.unary_stream is not None:
            return cast(
                "Handler[Req, Resp]",
                found._replace(unary_stream=self._stream(method, found.unary_stream)),
            )
        return handler  # no client-streaming RPC is audited today

    def _record(
        self,
        method: str,
        operation: str,
        context: grpc.aio.ServicerContext[Any, Any],
        error: BaseException | None,
    ) -> None:
        name, role = caller_identity.get()
        code = context.code()
        message = context.details() or ""
        if code is None or code == grpc.StatusCode.OK:
            if isinstance(error, Exception):  # not an abort: the call ended in UNKNOWN
                code, message = grpc.StatusCode.UNKNOWN, "unexpected error"
            elif error is not None:  # cancelled by its client or the server stopping
                code, message = grpc.StatusCode.CANCELLED, "the call was cancelled"
            else:
                code = grpc.StatusCode.OK
        number = code.value[0]
        self._audit.add(
            AuditRecord(
                0,
                time.time(),
                name,
                role,
                method[:MAX_TEXT],
                operation,
                int(number),
                (message if isinstance(message, str) else str(message))[:MAX_TEXT],
            )
        )

    def _unary(
        self, method: str, behavior: Callable[[Any, Any], Awaitable[Any]]
    ) -> Callable[[Any, Any], Awaitable[Any]]:
        async def run(request: Any, context: grpc.aio.ServicerContext[Any, Any]) -> Any:
            operation = _operation_of(method, request)
            try:
                response = await behavior(request, context)
            except BaseException as error:
                self._record(method, operation, context, error)
                raise
            self._record(method, operation or _operation_of(method, response), context, None)
            return response

        return run

    def _stream(
        self, method: str, behavior: Callable[[Any, Any], AsyncIterator[Any]]
    ) -> Callable[[Any, Any], AsyncIterator[Any]]:
        async def run(request: Any, context: grpc.aio.ServicerContext[Any, Any]) -> Any:
            operation = _operation_of(method, request)
            try:
                async for item in behavior(request, context):
                    yield item
            except BaseException as error:
                self._record(method, operation, context, error)
                raise
            self._record(method, operation, context, None)

        return run

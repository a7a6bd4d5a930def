"""ExecutiveService: operations over gRPC (AIP-151 long-running operations)."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import TYPE_CHECKING, Any, TypeAlias

import grpc
from btexec.server.events import RecordBroken, to_proto
from btexec.server.operations import ErrorKind, OperationError, OperationManager
from btexec.server.services.errors import abort, operation_id, store_read
from btexec.server.services.messages import operation_message, record_message
from btexec.v1 import executive_pb2 as ex
from btexec.v1 import executive_pb2_grpc
from google.longrunning import operations_pb2
from google.protobuf import empty_pb2

if TYPE_CHECKING:
    Context: TypeAlias = grpc.aio.ServicerContext[Any, Any]
MAX_PAGE = 1000


class ExecutiveService(executive_pb2_grpc.ExecutiveServiceServicer):
    def __init__(self, manager: OperationManager) -> None:
        self.manager = manager

    async def _past(self, error: OperationError, name: str, verb: str) -> OperationError:
        """NOT_FOUND in memory but in the record: an operation from before a restart."""
        if error.kind != ErrorKind.NOT_FOUND or not name:
            return error
        ident = operation_id(name)
        try:
            record = await store_read(self.manager.store.get_operation, ident)
        except OperationError as read_error:
            return read_error
        if record is None:
            return error
        return OperationError(
            ErrorKind.PRECONDITION,
            f"operation '{ident}' is from before the executive restarted; it can be read "
            f"but not {verb}: create a new operation from its tree",
        )

    async def CreateOperation(
        self, request: ex.CreateOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        try:
            if not request.HasField("behavior_tree"):
                raise OperationError(ErrorKind.INVALID, "behavior_tree: missing")
            # Compiling a large tree (CEL above all) takes a while: not on the event loop.
            compiled = await asyncio.to_thread(self.manager.compile, request.behavior_tree)
            operation = self.manager.add(compiled)
        except OperationError as error:
            await abort(context, error)
        return operation_message(operation)

    async def StartOperation(
        self, request: ex.StartOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        try:
            operation = self.manager.start(operation_id(request.name), request.rerun)
        except OperationError as error:
            await abort(context, await self._past(error, request.name, "started"))
        return operation_message(operation)

    async def GetOperation(
        self, request: ex.GetOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        try:
            ident = operation_id(request.name)
            if ident in self.manager.operations:
                return operation_message(self.manager.get(ident))
            record = await store_read(self.manager.store.get_operation, ident)
            if record is None:
                raise OperationError(ErrorKind.NOT_FOUND, f"no operation '{ident}'")
        except OperationError as error:
            await abort(context, error)
        return record_message(record)

    async def ListOperations(
        self, request: ex.ListOperationsRequest, context: Context
    ) -> ex.ListOperationsResponse:
        """Pages come from the store (every operation is recorded there, in creation order);
        operations still in memory answer with their live state."""
        try:
            if request.page_size < 0:
                raise OperationError(ErrorKind.INVALID, "page_size is negative")
            size = min(request.page_size or 100, MAX_PAGE)
            if (
                request.page_token
                and await store_read(self.manager.store.get_operation, request.page_token) is None
            ):
                raise OperationError(
                    ErrorKind.INVALID, f"page_token '{request.page_token}' is not valid"
                )
            await self.manager.writer.drain()  # the store has every state change queued so far
            records = await store_read(
                self.manager.store.list_operations,
                list(request.states),
                size + 1,
                request.page_token,
            )
        except OperationError as error:
            await abort(context, error)
        page = records[:size]
        live = self.manager.operations
        messages = [
            operation_message(live[r.operation_id]) if r.operation_id in live else record_message(r)
            for r in page
        ]
        token = page[-1].operation_id if len(records) > size else ""
        return ex.ListOperationsResponse(operations=messages, next_page_token=token)

    async def CancelOperation(
        self, request: ex.CancelOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        try:
            operation = self.manager.cancel(operation_id(request.name))
        except OperationError as error:
            await abort(context, await self._past(error, request.name, "cancelled"))
        return operation_message(operation)

    async def WaitOperation(
        self, request: ex.WaitOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        timeout = None
        if request.HasField("timeout"):
            timeout = request.timeout.ToTimedelta().total_seconds()
        remaining = context.time_remaining()
        if remaining is not None:
            timeout = remaining - 0.05 if timeout is None else min(timeout, remaining - 0.05)
        try:
            ident = operation_id(request.name)
            if ident not in self.manager.operations:  # a past operation is done already
                record = await store_read(self.manager.store.get_operation, ident)
                if record is None:
                    raise OperationError(ErrorKind.NOT_FOUND, f"no operation '{ident}'")
                return record_message(record)
            operation = await self.manager.wait(ident, timeout)
        except OperationError as error:
            await abort(context, error)
        return operation_message(operation)

    async def DeleteOperation(
        self, request: ex.DeleteOperationRequest, context: Context
    ) -> empty_pb2.Empty:
        try:
            ident = operation_id(request.name)
            if ident in self.manager.operations:
                self.manager.delete(ident)
            elif await store_read(self.manager.store.get_operation, ident) is not None:
                self.manager.writer.run(lambda: self.manager.store.delete_operation(ident))
                await self.manager.writer.drain()
            else:
                raise OperationError(ErrorKind.NOT_FOUND, f"no operation '{ident}'")
        except OperationError as error:
            await abort(context, error)
        return empty_pb2.Empty()

    async def SuspendOperation(
        self, request: ex.SuspendOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        try:
            operation = self.manager.suspend(operation_id(request.name))
        except OperationError as error:
            await abort(context, await self._past(error, request.name, "suspended"))
        return operation_message(operation)

    async def ResumeOperation(
        self, request: ex.ResumeOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        try:
            operation = self.manager.resume(operation_id(request.name))
        except OperationError as error:
            await abort(context, await self._past(error, request.name, "resumed"))
        return operation_message(operation)

    async def WatchOperation(
        self, request: ex.WatchOperationRequest, context: Context
    ) -> AsyncIterator[ex.NodeStateEvent]:
        try:
            ident = operation_id(request.name)
            operation = self.manager.operations.get(ident)
            if operation is None:
                record = await store_read(self.manager.store.get_operation, ident)
                if record is None:
                    raise OperationError(ErrorKind.NOT_FOUND, f"no operation '{ident}'")
        except OperationError as error:
            await abort(context, error)
        if operation is None:
            try:
                stored = await store_read(self.manager.store.events, ident, request.after_sequence)
            except OperationError as error:
                await abort(context, error)
            if request.after_sequence == 0 and stored:
                last = stored[-1].execution  # the current (last) execution only, as documented
                stored = [e for e in stored if e.execution == last]
            for record_event in stored:
                yield to_proto(record_event)
            return
        after = request.after_sequence
        if after == 0 and operation.execution > 1:
            after = operation.log.first_sequence_of_execution(operation.execution)
        try:
            async for event in operation.log.follow(after):
                yield to_proto(event)
        except RecordBroken as broken:
            await context.abort(grpc.StatusCode.DATA_LOSS, str(broken))

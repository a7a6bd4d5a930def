"""ExecutiveService: operations over gRPC (AIP-151 long-running operations)."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from typing import TYPE_CHECKING, Any, TypeAlias

import grpc
from btexec.server.events import to_proto
from btexec.server.operations import ErrorKind, OperationError, OperationManager
from btexec.server.services.errors import abort, operation_id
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

    async def CreateOperation(
        self, request: ex.CreateOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        try:
            if not request.HasField("behavior_tree"):
                raise OperationError(ErrorKind.INVALID, "behavior_tree: missing")
            operation = self.manager.create(request.behavior_tree)
        except OperationError as error:
            await abort(context, error)
        return operation_message(operation)

    async def StartOperation(
        self, request: ex.StartOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        try:
            operation = self.manager.start(operation_id(request.name), request.rerun)
        except OperationError as error:
            await abort(context, error)
        return operation_message(operation)

    async def GetOperation(
        self, request: ex.GetOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        try:
            ident = operation_id(request.name)
            if ident in self.manager.operations:
                return operation_message(self.manager.get(ident))
            record = await asyncio.to_thread(self.manager.store.get_operation, ident)
            if record is None:
                raise OperationError(ErrorKind.NOT_FOUND, f"no operation '{ident}'")
        except OperationError as error:
            await abort(context, error)
        return record_message(record)

    async def ListOperations(
        self, request: ex.ListOperationsRequest, context: Context
    ) -> ex.ListOperationsResponse:
        if request.page_size < 0:
            await abort(context, OperationError(ErrorKind.INVALID, "page_size is negative"))
        size = min(request.page_size or 100, MAX_PAGE)
        states = set(request.states)
        live = {op.id: op.record() for op in self.manager.operations.values()}
        stored = await asyncio.to_thread(self.manager.store.list_operations, (), 1_000_000, "")
        records = {r.operation_id: r for r in stored}
        records.update(live)
        ordered = sorted(records.values(), key=lambda r: (r.create_time, r.operation_id))
        ordered = [r for r in ordered if not states or r.state in states]
        if request.page_token:
            ids = [r.operation_id for r in ordered]
            if request.page_token not in ids:
                await abort(
                    context,
                    OperationError(
                        ErrorKind.INVALID, f"page_token '{request.page_token}' is not valid"
                    ),
                )
            ordered = ordered[ids.index(request.page_token) + 1 :]
        page = ordered[:size]
        token = page[-1].operation_id if len(ordered) > size else ""
        return ex.ListOperationsResponse(
            operations=[record_message(r) for r in page], next_page_token=token
        )

    async def CancelOperation(
        self, request: ex.CancelOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        try:
            operation = self.manager.cancel(operation_id(request.name))
        except OperationError as error:
            await abort(context, error)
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
            operation = await self.manager.wait(operation_id(request.name), timeout)
        except OperationError as error:
            await abort(context, error)
        return operation_message(operation)

    async def DeleteOperation(
        self, request: ex.DeleteOperationRequest, context: Context
    ) -> empty_pb2.Empty:
        try:
            self.manager.delete(operation_id(request.name))
        except OperationError as error:
            await abort(context, error)
        return empty_pb2.Empty()

    async def SuspendOperation(
        self, request: ex.SuspendOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        try:
            operation = self.manager.suspend(operation_id(request.name))
        except OperationError as error:
            await abort(context, error)
        return operation_message(operation)

    async def ResumeOperation(
        self, request: ex.ResumeOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        try:
            operation = self.manager.resume(operation_id(request.name))
        except OperationError as error:
            await abort(context, error)
        return operation_message(operation)

    async def WatchOperation(
        self, request: ex.WatchOperationRequest, context: Context
    ) -> AsyncIterator[ex.NodeStateEvent]:
        try:
            ident = operation_id(request.name)
            operation = self.manager.operations.get(ident)
            if operation is None:
                record = await asyncio.to_thread(self.manager.store.get_operation, ident)
                if record is None:
                    raise OperationError(ErrorKind.NOT_FOUND, f"no operation '{ident}'")
        except OperationError as error:
            await abort(context, error)
        if operation is None:
            stored = await asyncio.to_thread(
                self.manager.store.events, ident, request.after_sequence
            )
            for record_event in stored:
                yield to_proto(record_event)
            return
        after = request.after_sequence
        if after == 0 and operation.execution > 1:
            after = operation.log.first_sequence_of_execution(operation.execution)
        async for event in operation.log.follow(after):
            yield to_proto(event)

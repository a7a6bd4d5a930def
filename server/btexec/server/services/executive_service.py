"""ExecutiveService: operations over gRPC (AIP-151 long-running operations)."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncGenerator, AsyncIterator, Callable

import grpc
from btexec.server.events import EventLog, EventRecord, RecordBroken, message_sized, to_proto
from btexec.server.loop_lag import LoopLagMonitor
from btexec.server.operations import ErrorKind, Operation, OperationError, OperationManager
from btexec.server.security.ownership import check_owner, creator_name, listed_creator
from btexec.server.services.atomic_start import taken_back
from btexec.server.services.debug_service import (
    DebugHandlers,
    execution_history,
    resume_with,
    start_with,
)
from btexec.server.services.errors import (
    Context,
    abort,
    operation_id,
    request_timeout,
    short,
    translated,
)
from btexec.server.services.list_view import listed
from btexec.server.services.messages import record_message
from btexec.server.services.operation_answers import operation_answer
from btexec.server.services.watch_pacing import WatchPacing
from btexec.server.services.watchers import Watchers
from btexec.server.store.base import OperationRecord
from btexec.v1 import executive_pb2 as ex
from btexec.v1 import executive_pb2_grpc
from btexec.v1.enums import OPERATION_ENDS
from google.longrunning import operations_pb2
from google.protobuf import empty_pb2

MAX_PAGE = 1000
FINAL_ANSWER_SECONDS = 10.0
"""How long a watch with with_operation waits, after the last event, for the operation's
answer (committed: it waits for the record) before it ends without it."""


class ExecutiveService(DebugHandlers, executive_pb2_grpc.ExecutiveServiceServicer):
    def __init__(self, manager: OperationManager, loop_lag: LoopLagMonitor | None = None) -> None:
        """`loop_lag`: the executive's probe; with it, the streams of an operation watched
        several times are paced while the loop runs late (watch_pacing.py)."""
        self.manager = manager
        limits = manager.limits
        self.watchers = Watchers(limits.max_watchers, limits.max_watchers_per_operation)
        self.pacing = None if loop_lag is None else WatchPacing(loop_lag, self.watchers)

    async def _told(self, operation: Operation) -> operations_pb2.Operation:
        """Every answer about a live operation: what the record holds (DESIGN §10), once
        committed, never the state in memory that a crash could still take back."""
        return operation_answer(await self.manager.settled(operation))

    async def _control(
        self, name: str, verb: str, action: Callable[[str], Operation]
    ) -> operations_pb2.Operation:
        """Start, cancel, suspend or resume; a past operation says it cannot be controlled."""
        ident = operation_id(name)
        operation = self.manager.held(ident)
        if operation is None:
            stored = await self.manager.stored(ident)  # NOT_FOUND unless the record has it
            check_owner(ident, stored.creator)  # an operator controls only its own
            raise OperationError(
                ErrorKind.PRECONDITION,
                f"operation '{ident}' is from before the executive restarted, or finished "
                f"beyond the last --keep-in-memory; it can be read but not {verb}: create a "
                "new operation from its tree",
            )
        check_owner(ident, operation.creator)
        return await self._told(action(ident))

    @translated
    async def CreateOperation(
        self, request: ex.CreateOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        if not request.HasField("behavior_tree"):
            raise OperationError(ErrorKind.INVALID, "behavior_tree: missing")
        # With start, the mode is checked before anything is created (start_with raises).
        start = (
            start_with(
                self.manager, ex.StartOperationRequest(execution_mode=request.execution_mode)
            )
            if request.start
            else None
        )
        self.manager.check_room()  # before compiling a tree that could not be held anyway
        # Compiling a large tree (CEL above all) takes a while: not on the event loop.
        compiled = await asyncio.to_thread(self.manager.compile, request.behavior_tree)
        operation = self.manager.add(compiled, creator=creator_name())
        if start is not None:
            # Started as StartOperation would start it, answered once both the creation
            # and the start are committed: one round trip and one commit wait less. A start
            # that fails takes the creation back (atomic_start.py).
            try:
                return await self._told(start(operation.id))
            except OperationError as error:
                raise await taken_back(self.manager, operation, error) from None
        await asyncio.sleep(0)  # adding copied the tree: the loop runs before the answer
        return await self._told(operation)

    @translated
    async def StartOperation(
        self, request: ex.StartOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        history = None
        held = self.manager.held(operation_id(request.name))
        if request.recovery_nodes and held is not None and held.execution:
            check_owner(held.id, held.creator)  # before reading the record for it
            history = await execution_history(self.manager, held)  # the plan's, read first
        return await self._control(
            request.name, "started", start_with(self.manager, request, history)
        )

    @translated
    async def CancelOperation(
        self, request: ex.CancelOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        return await self._control(request.name, "cancelled", self.manager.cancel)

    @translated
    async def SuspendOperation(
        self, request: ex.SuspendOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        return await self._control(request.name, "suspended", self.manager.suspend)

    @translated
    async def ResumeOperation(
        self, request: ex.ResumeOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        return await self._control(request.name, "resumed", resume_with(self.manager, request))

    @translated
    async def GetOperation(
        self, request: ex.GetOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        return await self._answer(operation_id(request.name))

    async def _answer(self, ident: str) -> operations_pb2.Operation:
        """GetOperation's answer: live as committed, else as the record holds it."""
        operation = self.manager.held(ident)
        if operation is not None:
            return await self._told(operation)
        return record_message(await self.manager.stored(ident))

    @translated
    async def ListOperations(
        self, request: ex.ListOperationsRequest, context: Context
    ) -> ex.ListOperationsResponse:
        """Pages come from the store (every operation is recorded there, in creation order);
        operations still in memory answer with their live state. Each tree is listed by its
        name and id only (GetOperation has it whole, with node states): rendering and
        copying every live tree of 100,000 nodes held the event loop for over a second."""
        if request.page_size < 0:
            raise OperationError(ErrorKind.INVALID, "page_size is negative")
        size = min(request.page_size or 100, MAX_PAGE)
        for state in request.states:
            if state not in ex.OperationState.values():
                raise OperationError(ErrorKind.INVALID, f"states: unknown state {state}")
        short(request.page_token, "page_token")
        creator = listed_creator(request.creator, request.mine)
        if request.page_token and not await self.manager.recorded(request.page_token):
            raise OperationError(
                ErrorKind.INVALID, f"page_token '{request.page_token}' is not valid"
            )
        records = await self.manager.listed(
            list(request.states), size + 1, request.page_token, creator
        )
        page = records[:size]
        messages = await asyncio.gather(*(self._listed(record) for record in page))
        token = page[-1].operation_id if len(records) > size else ""
        return ex.ListOperationsResponse(operations=messages, next_page_token=token)

    async def _listed(self, record: OperationRecord) -> operations_pb2.Operation:
        """A listed operation: as committed since (if live), else as the page read it."""
        operation = self.manager.held(record.operation_id)
        if operation is not None:
            with contextlib.suppress(OperationError):  # record broke: the row read holds
                return record_message(
                    listed(await self.manager.settled(operation, with_states=False))
                )
        return record_message(await asyncio.to_thread(listed, record))

    @translated
    async def WaitOperation(
        self, request: ex.WaitOperationRequest, context: Context
    ) -> operations_pb2.Operation:
        timeout = None
        if request.HasField("timeout"):
            timeout = request_timeout(request.timeout)
        remaining = context.time_remaining()
        if remaining is not None:
            timeout = remaining - 0.05 if timeout is None else min(timeout, remaining - 0.05)
        ident = operation_id(request.name)
        if self.manager.held(ident) is None:  # a past operation is done already
            return record_message(await self.manager.stored(ident))
        return await self._told(await self.manager.wait(ident, timeout))

    @translated
    async def DeleteOperation(
        self, request: ex.DeleteOperationRequest, context: Context
    ) -> empty_pb2.Empty:
        ident = operation_id(request.name)
        operation = self.manager.held(ident)
        creator = operation.creator if operation else (await self.manager.stored(ident)).creator
        check_owner(ident, creator)
        await self.manager.forget(ident)  # answered once the record no longer has it
        return empty_pb2.Empty()

    async def WatchOperation(
        self, request: ex.WatchOperationRequest, context: Context
    ) -> AsyncIterator[ex.NodeStateEvent]:
        ident = await self._acquire(request, context)
        try:
            async with contextlib.aclosing(self._watch(ident, request, context)) as parts:
                async for log, records in parts:
                    if log is None:
                        for record in records:
                            yield to_proto(record)
                    else:
                        for record in records:
                            yield log.wire(record)
        finally:  # however the stream ends: done, cancelled by its client, or aborted
            self.watchers.release(ident)

    async def WatchOperationBatches(
        self, request: ex.WatchOperationBatchesRequest, context: Context
    ) -> AsyncIterator[ex.NodeStateEventBatch]:
        """WatchOperation's events, as many to a message as were committed meanwhile: under
        load (many watchers, a slow client) the stream sends fewer, larger messages, and
        watchers at the same place share one message (EventLog.wire_batch). With
        with_operation, a last message holds the operation as it ended."""
        ident = await self._acquire(request, context)
        try:
            async with contextlib.aclosing(self._watch(ident, request, context)) as parts:
                async for log, records in parts:
                    if log is None:
                        yield ex.NodeStateEventBatch(events=[to_proto(r) for r in records])
                    else:
                        yield log.wire_batch(records)
            if request.with_operation:
                # GetOperation's answer now, on the stream the client already has open:
                # the round trip it would take after the last event. Were that answer an
                # error, or slower than FINAL_ANSWER_SECONDS (a stuck record), the stream
                # just ends: the client's GetOperation then meets it, under its own timeout.
                with contextlib.suppress(OperationError, TimeoutError):
                    async with asyncio.timeout(FINAL_ANSWER_SECONDS):
                        final = await self._answer(ident)
                    yield ex.NodeStateEventBatch(operation=final)
        finally:
            self.watchers.release(ident)

    async def _acquire(
        self, request: ex.WatchOperationRequest | ex.WatchOperationBatchesRequest, context: Context
    ) -> str:
        """The watched operation's id, with a slot for the stream (aborts past a limit)."""
        try:
            ident = operation_id(request.name)
            self.watchers.acquire(ident)
        except OperationError as error:
            await abort(context, error)
        return ident

    async def _watch(
        self,
        ident: str,
        request: ex.WatchOperationRequest | ex.WatchOperationBatchesRequest,
        context: Context,
    ) -> AsyncGenerator[tuple[EventLog | None, list[EventRecord]]]:
        """The stream's events in lists (what was committed together, or meanwhile), with
        the live log they come from (None: read back from the store), whose wire forms
        every watcher shares."""
        try:
            operation = self.manager.held(ident)
            stored = []
            if operation is None:
                await self.manager.stored(ident)
                stored = await self.manager.stored_events(ident, request.after_sequence)
        except OperationError as error:
            await abort(context, error)
        # The stream's headers go out now, before any event: a client that waits for them
        # (call.initial_metadata()) knows its stream is in place, so it can start the
        # operation and see every event live instead of as a replay.
        await context.send_initial_metadata(())
        if operation is None:
            if request.after_sequence == 0 and stored:
                last = stored[-1].execution  # the current (last) execution only, as documented
                stored = [e for e in stored if e.execution == last]
            for part in message_sized(stored):
                yield None, part
            return
        after = request.after_sequence
        if after == 0 and operation.execution > 1:
            after = operation.log.first_sequence_of_execution(operation.execution)
        log = operation.log
        pacing = self.pacing if isinstance(request, ex.WatchOperationBatchesRequest) else None
        try:
            async for batch in log.follow_batches(after):
                for part in message_sized(batch):
                    yield log, part
                ended = batch[-1].operation_state in OPERATION_ENDS
                if pacing is not None and not ended and (delay := pacing.delay(ident)):
                    await asyncio.sleep(delay)  # what is committed meanwhile joins the next
        except RecordBroken as broken:
            await context.abort(grpc.StatusCode.DATA_LOSS, str(broken))

"""BlackboardService: read, write and await one operation's blackboard over gRPC.

Live operations answer from memory; past ones (after a restart) from the store.

Every write is an event (blackboard.py), and an answer about a live operation is
returned only once the events up to the view it reports are committed (DESIGN §10): a
value told is a value the record holds. A write (UpdateValue, DeleteValue) answers once
its own event is committed; if the record breaks first, the answer is UNAVAILABLE.
"""

from __future__ import annotations

import asyncio
import functools
from collections.abc import Awaitable, Callable
from typing import Any, Protocol, TypeVar

import grpc
from btexec.server import cel_values
from btexec.server.blackboard import Blackboard, BlackboardFull
from btexec.server.cel import (
    CelCompileError,
    CelCostError,
    CelError,
    UnknownKeyError,
    compile_expression,
)
from btexec.server.cel.pacing import free_paced
from btexec.server.cel.slicing import sliced
from btexec.server.operations import ACCEPTED, ErrorKind, OperationError, OperationManager
from btexec.server.security.ownership import require_owner
from btexec.server.services.errors import (
    Context,
    blackboard_key,
    operation_id,
    request_timeout,
    translated,
)
from btexec.server.services.value_pages import page_of_values
from btexec.v1 import blackboard_pb2 as bb
from btexec.v1 import blackboard_pb2_grpc
from btexec.v1.enums import OPERATION_ENDS
from google.protobuf import any_pb2, empty_pb2, struct_pb2
from google.protobuf.message import DecodeError, Message

MAX_VALUE_BYTES = 4 * 1024 * 1024


class _AboutOperation(Protocol):
    """A Blackboard request: each names its operation."""

    @property
    def operation(self) -> str: ...


Q = TypeVar("Q", bound=_AboutOperation)
R = TypeVar("R")


def _committed_first(
    handler: Callable[[BlackboardService, Q, Context], Awaitable[R]],
) -> Callable[[BlackboardService, Q, Context], Awaitable[R]]:
    """A Blackboard RPC answers only once what its answer says (values read, written,
    deleted, or computed from) is in the record (DESIGN §10: nothing told before it is
    durable): its handler's answer, then _committed. A refusal goes out at once."""

    @functools.wraps(handler)
    async def answer(self: BlackboardService, request: Q, context: Context) -> R:
        answered = await handler(self, request, context)
        await self._committed(request.operation)
        return answered

    return answer


class BlackboardService(blackboard_pb2_grpc.BlackboardServiceServicer):
    def __init__(self, manager: OperationManager) -> None:
        self.manager = manager

    async def _board(self, name: str) -> Blackboard:
        """The live blackboard, or one rebuilt from the store for a past operation."""
        ident = operation_id(name, "operation")
        operation = self.manager.held(ident)
        if operation is not None:
            return operation.blackboard
        await self.manager.stored(ident)  # NOT_FOUND unless the record has it
        board = Blackboard(self.manager.resolve)
        for key, value in (await self.manager.stored_blackboard(ident)).items():
            board.set_any(key, value)
        return board

    @staticmethod
    def _value(board: Blackboard, key: str, include: bool = True) -> bb.BlackboardValue:
        value = bb.BlackboardValue(key=key, type_url=board.type_url(key))
        if include:
            value.value.CopyFrom(board.get_any(key))
        return value

    async def _committed(self, name: str) -> None:
        """Until what a live operation's blackboard holds now is committed (no-op for a
        past one): every write so far has an event at or below the log's last sequence."""
        operation = self.manager.held(operation_id(name, "operation"))
        if operation is None:
            return
        if not await self.manager.events_durable(operation):
            raise OperationError(
                ErrorKind.UNAVAILABLE,
                f"operation '{operation.id}': {operation.log.broken or 'a write failed'}; "
                "the blackboard's latest values are not in the record",
            )

    def _keep_final(self, name: str) -> None:
        """A write to a finished (or never started) operation: its row goes with the write's
        event (its last_sequence counts it), and a finished execution's saved blackboard
        follows it (queued before the event, so the record never lacks a value it told)."""
        operation = self.manager.held(operation_id(name, "operation"))
        if operation is None or operation.state not in (ACCEPTED, *OPERATION_ENDS):
            return  # a run's row goes with its next state event
        if operation.finished:
            self.manager.keep_final_blackboard(operation)
        operation.pending_row = operation.record(with_states=operation.finished)

    def _live_board(self, name: str) -> Blackboard:
        """Writes go to an operation the executive holds (each is an event in its record)."""
        return self.manager.get(operation_id(name, "operation")).blackboard

    async def _owned_board(self, name: str, context: Context) -> Blackboard:
        """A live blackboard the caller may write: its operation's creator, or admin."""
        operation = self.manager.get(operation_id(name, "operation"))
        await require_owner(context, operation.id, operation.creator)
        return operation.blackboard

    @translated
    @_committed_first
    async def GetValue(self, request: bb.GetValueRequest, context: Context) -> bb.BlackboardValue:
        blackboard_key(request.key)
        board = await self._board(request.operation)
        if request.key not in board:
            raise OperationError(
                ErrorKind.NOT_FOUND, f"no blackboard key '{request.key}' in {request.operation}"
            )
        return self._value(board, request.key)

    @translated
    @_committed_first
    async def ListValues(
        self, request: bb.ListValuesRequest, context: Context
    ) -> bb.ListValuesResponse:
        board = await self._board(request.operation)
        return page_of_values(
            board,
            lambda key: self._value(board, key, request.include_values),
            request.page_size,
            request.page_token,
        )

    @translated
    @_committed_first
    async def UpdateValue(
        self, request: bb.UpdateValueRequest, context: Context
    ) -> bb.BlackboardValue:
        board = await self._owned_board(request.operation, context)
        self._check_write(request.key, request.value)
        message = await self._parsed(request.value)  # the board may change meanwhile:
        try:  # its room is checked after
            board.check_room(request.key, request.value)
        except BlackboardFull as full:
            raise OperationError(ErrorKind.EXHAUSTED, str(full)) from None
        # with its parsed message: a read does not parse the value again
        board.set_any(request.key, request.value, message=message)
        self._keep_final(request.operation)
        return self._value(board, request.key)

    def _check_write(self, key: str, value: any_pb2.Any) -> None:
        blackboard_key(key)
        if not value.type_url:
            raise OperationError(ErrorKind.INVALID, "value: missing (an Any with a type_url)")
        if value.ByteSize() > MAX_VALUE_BYTES:
            raise OperationError(
                ErrorKind.INVALID,
                f"value is {value.ByteSize()} bytes; the limit is {MAX_VALUE_BYTES}",
            )

    async def _parsed(self, value: any_pb2.Any) -> Message:
        """The value, unpacked (a big one in pieces, in slices: a 3.8 MB ListValue's whole
        parse held the loop ~30 ms); raises OperationError (INVALID) naming what is wrong."""
        try:
            if len(value.value) > cel_values.PACED_PARSE_BYTES:
                return await sliced(cel_values.parse_paced, value, self.manager.resolve)
            return self.manager.resolve(value)
        except (KeyError, ValueError) as error:
            raise OperationError(ErrorKind.INVALID, f"value: {error}") from None
        except DecodeError:
            name = value.type_url.rsplit("/", 1)[-1]
            raise OperationError(ErrorKind.INVALID, f"value: not a valid {name}") from None

    @translated
    @_committed_first
    async def DeleteValue(
        self, request: bb.DeleteValueRequest, context: Context
    ) -> empty_pb2.Empty:
        blackboard_key(request.key)
        if not (await self._owned_board(request.operation, context)).remove(request.key):
            raise OperationError(ErrorKind.NOT_FOUND, f"no blackboard key '{request.key}'")
        self._keep_final(request.operation)
        return empty_pb2.Empty()

    @translated
    @_committed_first
    async def AwaitValue(
        self, request: bb.AwaitValueRequest, context: Context
    ) -> bb.BlackboardValue:
        timeout = request_timeout(request.timeout) if request.HasField("timeout") else None
        blackboard_key(request.key)
        ident = operation_id(request.operation, "operation")
        board = await self._board(request.operation)
        if self.manager.held(ident) is None and request.key not in board:
            raise OperationError(
                ErrorKind.NOT_FOUND,
                f"no blackboard key '{request.key}' in {request.operation} (it has finished)",
            )
        try:
            await asyncio.wait_for(board.wait_for(request.key), timeout)
        except KeyError as gone:
            raise OperationError(ErrorKind.NOT_FOUND, str(gone.args[0])) from None
        except TimeoutError:
            await context.abort(
                grpc.StatusCode.DEADLINE_EXCEEDED,
                f"blackboard key '{request.key}' did not appear within {timeout} s",
            )
        return self._value(board, request.key)

    @translated
    @_committed_first
    async def Evaluate(self, request: bb.EvaluateRequest, context: Context) -> bb.EvaluateResponse:
        board = await self._board(request.operation)
        try:  # parsing 4 KB takes celpy ~0.3 s: in slices, the loop running between them
            expression = await sliced(compile_expression, request.cel_expression)
        except CelCompileError as error:  # a cost estimate over the limit names it
            raise OperationError(ErrorKind.INVALID, f"cel_expression: {error}") from None
        try:  # past its inline share, the evaluation continues in slices
            result = await expression.evaluate_async(board)
        except CelCostError as error:
            raise OperationError(ErrorKind.EXHAUSTED, f"cel_expression: {error}") from None
        except UnknownKeyError as error:
            raise OperationError(
                ErrorKind.NOT_FOUND, f"'{request.cel_expression}': {error}"
            ) from None
        except CelError as error:
            raise OperationError(
                ErrorKind.PRECONDITION, f"'{request.cel_expression}': {error}"
            ) from None
        answer = bb.EvaluateResponse(cel_type=cel_values.cel_type_name(result))
        if isinstance(result, list | dict):  # a large one (up to the cost limit): in slices,
            box = [result]  # filled in place (no copy) and freed in slices after (pacing.py)
            del result
            await sliced(_fill_and_free, answer.value, box)
        else:
            cel_values.fill_value(answer.value, result)
        return answer


def _fill_and_free(target: struct_pb2.Value, box: list[Any]) -> None:
    """Fills ``target`` with the JSON-like form of ``box``'s value, then frees the value."""
    cel_values.fill_value(target, box[0])
    free_paced(box)

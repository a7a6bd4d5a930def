"""The ExecutiveService's debugging RPCs (breakpoints, execution settings): a mixin, so the
service stays one gRPC servicer while this concern lives apart (debugging.py has the rules)."""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Callable
from typing import TypeVar

from btexec.server.debugging import DebugError
from btexec.server.events import EventRecord
from btexec.server.operations import (
    ACTIVE,
    SUSPENDED,
    SUSPENDING,
    ErrorKind,
    Operation,
    OperationError,
    OperationManager,
    state_name,
)
from btexec.server.security.ownership import check_owner
from btexec.server.services.errors import Context, operation_id, translated
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from btexec.v1.enums import known
from google.protobuf import empty_pb2

log = logging.getLogger(__name__)
T = TypeVar("T")
KINDS = {
    "invalid": ErrorKind.INVALID,
    "not_found": ErrorKind.NOT_FOUND,
    "precondition": ErrorKind.PRECONDITION,
}


def debugged(operation: Operation, change: Callable[[], T]) -> T:
    """A change to an operation's debugger; a running execution starts consulting it."""
    try:
        result = change()
    except DebugError as error:
        raise OperationError(KINDS[error.kind], error.message) from None
    context = operation.context
    if context is not None and not operation.finished:
        context.debugger = operation.debug if operation.debug.active() else None
    return result


async def execution_history(manager: OperationManager, operation: Operation) -> list[EventRecord]:
    """The events of the operation's last execution, whole, for a restart's plan (its
    counters and replayed choices): memory keeps only the last ones of a long execution
    (events.py drops what the record has, down to 100 once finished), so the beginning
    comes from the record then. A record that cannot be read is UNAVAILABLE."""
    execution = operation.execution
    records = operation.log.records
    held = [r for r in records if r.execution == execution]
    if not records or records[0].sequence == 1 or records[0].execution < execution:
        return held  # memory still holds the execution's first event
    stored = [r for r in await manager.stored_events(operation.id, 0) if r.execution == execution]
    last = stored[-1].sequence if stored else 0
    return stored + [r for r in held if r.sequence > last]


def _history(operation: Operation, fetched: list[EventRecord] | None) -> list[EventRecord]:
    """`fetched` (execution_history) if it is still of the last execution, else what memory
    holds of it."""
    if fetched and fetched[0].execution == operation.execution:
        return fetched
    return [r for r in operation.log.records if r.execution == operation.execution]


def start_with(
    manager: OperationManager,
    request: ex.StartOperationRequest,
    history: list[EventRecord] | None = None,
) -> Callable[[str], Operation]:
    """StartOperation's action: rerun, execution_mode (an unknown mode is INVALID_ARGUMENT),
    and a restart from recovery_nodes, checked and planned before anything is reset, from
    `history` (execution_history, read before) when it is of the last execution."""
    mode = request.execution_mode
    if mode not in known(ex.ExecutionMode):
        raise OperationError(
            ErrorKind.INVALID, f"execution_mode: unknown mode {mode} (NORMAL or STEP_WISE)"
        )
    step_wise = mode == ex.EXECUTION_MODE_STEP_WISE
    points = [(node.tree_id, node.node_id) for node in request.recovery_nodes]

    def start(ident: str) -> Operation:
        operation = manager.get(ident)
        if operation.state == SUSPENDED and points:
            return restart_suspended(
                manager, operation, points, step_wise, request, _history(operation, history)
            )
        if operation.state in ACTIVE and points:
            raise OperationError(
                ErrorKind.PRECONDITION,
                f"operation '{ident}' is {state_name(operation.state)}; a restart from nodes "
                "needs a FAILED, CANCELED, SUCCEEDED or SUSPENDED operation"
                + (
                    " (SUSPENDING: wait for its in-flight skill calls to end)"
                    if operation.state == SUSPENDING
                    else ""
                ),
            )
        if operation.state in ACTIVE:
            return manager.start(ident, request.rerun, step_wise)  # refused, naming the state
        if not points:
            operation.debug.clear_restart()
            return manager.start(ident, request.rerun, step_wise, request.keep_blackboard)
        if not operation.execution:
            raise OperationError(
                ErrorKind.PRECONDITION,
                f"operation '{ident}' has not run yet; recovery_nodes restart a finished one",
            )
        last = _history(operation, history)
        debugged(operation, lambda: operation.debug.plan_restart(points, last))
        return manager.start(ident, True, step_wise, request.keep_blackboard)

    return start


def restart_suspended(
    manager: OperationManager,
    operation: Operation,
    points: list[tuple[str, int]],
    step_wise: bool,
    request: ex.StartOperationRequest,
    history: list[EventRecord],
) -> Operation:
    """A restart from nodes of a SUSPENDED operation: the nodes are checked and the restart
    planned first (bad input leaves the suspension as it was); then the suspended execution
    is cancelled, as CancelOperation would (no skill call is in flight while SUSPENDED, so
    only the held nodes and their running ancestors end CANCELED; the CANCELING event says
    why), and once it has ended, with its blackboard saved, the next execution starts from
    the nodes. Each execution keeps its own number in the record. Answers about the
    operation wait meanwhile (Operation.turning), so StartOperation answers RUNNING. A
    CancelOperation in between (the operation is CANCELING then) calls the restart off."""
    debugged(operation, lambda: operation.debug.plan_restart(points, history))
    old = operation.context
    assert old is not None
    old.debugger = None  # the ending execution's nodes pass no breakpoint on their way out
    where = ", ".join(f"{tree_id}:{node_id}" for tree_id, node_id in points)
    manager.cancel(operation.id, f"ended for a restart from recovery_nodes {where}")

    async def turn() -> None:
        await operation.done.wait()
        try:
            manager.start(operation.id, True, step_wise, request.keep_blackboard)
        except OperationError as error:  # the record broke meanwhile: it says so itself
            log.warning("restart of %s did not start: %s", operation.name, error.message)
            operation.debug.clear_restart()

    def turned(task: asyncio.Future[None]) -> None:
        """Also when CancelOperation cancelled the turn, even before its first step."""
        operation.turning = None
        if task.cancelled():  # it ends CANCELED: no restart
            operation.debug.clear_restart()

    operation.turning = asyncio.ensure_future(turn())
    operation.turning.add_done_callback(turned)
    return operation


def resume_with(
    manager: OperationManager, request: ex.ResumeOperationRequest
) -> Callable[[str], Operation]:
    """ResumeOperation's action with its mode (an unknown mode is INVALID_ARGUMENT)."""
    mode = request.mode
    if mode not in known(ex.ResumeMode):
        raise OperationError(
            ErrorKind.INVALID, f"mode: unknown resume mode {mode} (CONTINUE, STEP or NEXT)"
        )
    return lambda ident: manager.resume(ident, mode)


class DebugHandlers:
    """CreateBreakpoint, DeleteBreakpoint, ListBreakpoints, DeleteAllBreakpoints and
    SetNodeExecutionSettings, on operations the executive holds in memory."""

    manager: OperationManager

    def _held(self, name: str) -> Operation:
        ident = operation_id(name)
        operation = self.manager.held(ident)
        if operation is None:
            raise OperationError(
                ErrorKind.NOT_FOUND,
                f"no operation '{ident}' in memory (breakpoints and execution settings are "
                "set on operations the executive holds: created since it started, within "
                "--keep-in-memory)",
            )
        return operation

    def _changed(self, name: str, change: Callable[[Operation], T]) -> T:
        """`change` made to the debugger of an operation the caller may change (an operator
        only its own, admin any): NOT_FOUND, PERMISSION_DENIED, then the change's own
        refusals, as `debugged` turns them."""
        operation = self._held(name)
        check_owner(operation.id, operation.creator)
        return debugged(operation, lambda: change(operation))

    @staticmethod
    def _point(request: ex.CreateBreakpointRequest | ex.DeleteBreakpointRequest) -> bt.Breakpoint:
        if not request.HasField("breakpoint"):
            raise OperationError(ErrorKind.INVALID, "breakpoint: missing")
        return request.breakpoint

    @translated
    async def CreateBreakpoint(
        self, request: ex.CreateBreakpointRequest, context: Context
    ) -> bt.Breakpoint:
        return self._changed(
            request.name, lambda operation: operation.debug.add_breakpoint(self._point(request))
        )

    @translated
    async def DeleteBreakpoint(
        self, request: ex.DeleteBreakpointRequest, context: Context
    ) -> empty_pb2.Empty:
        self._changed(
            request.name, lambda operation: operation.debug.delete_breakpoint(self._point(request))
        )
        return empty_pb2.Empty()

    @translated
    async def ListBreakpoints(
        self, request: ex.ListBreakpointsRequest, context: Context
    ) -> ex.ListBreakpointsResponse:
        operation = self._held(request.name)
        response = ex.ListBreakpointsResponse()
        for point, from_decorator in operation.debug.breakpoints():
            response.breakpoints.append(point)
            response.from_decorator.append(from_decorator)
        return response

    @translated
    async def DeleteAllBreakpoints(
        self, request: ex.DeleteAllBreakpointsRequest, context: Context
    ) -> empty_pb2.Empty:
        self._changed(request.name, lambda operation: operation.debug.runtime_breakpoints.clear())
        return empty_pb2.Empty()

    @translated
    async def SetNodeExecutionSettings(
        self, request: ex.SetNodeExecutionSettingsRequest, context: Context
    ) -> ex.SetNodeExecutionSettingsResponse:
        self._changed(
            request.name,
            lambda operation: operation.debug.set_settings(
                request.tree_id, request.node_id, request.execution_settings
            ),
        )
        return ex.SetNodeExecutionSettingsResponse()

"""Operations: a loaded tree, its runs, its blackboard and its events.

States: ACCEPTED -> RUNNING (-> SUSPENDING -> SUSPENDED -> RUNNING; executive.proto has
the suspension's rules) -> CANCELING -> CANCELED, or
RUNNING -> SUCCEEDED | FAILED. A finished operation runs again only when
asked explicitly (rerun); each execution starts with a cleared blackboard and
keeps it after the end. Nothing here knows of gRPC: errors are
OperationError with a kind the service layer maps to a status code.
"""

from __future__ import annotations

import asyncio
import builtins
import contextlib
import logging
import time
import uuid
from collections.abc import Awaitable, Callable, Iterable
from dataclasses import dataclass
from enum import Enum
from typing import Any, TypeVar

from btexec.server.blackboard import Blackboard
from btexec.server.budget import BudgetLimits, EventBudget
from btexec.server.compiler import CompiledTree, Limits, TreeSource, compile_tree
from btexec.server.context import Cause, ExecutionContext, SkillInvoker
from btexec.server.debugging import Debugger, check_tree
from btexec.server.events import EventLog, EventRecord
from btexec.server.failures import Failure
from btexec.server.nodes.base import CANCELING, RUNNING
from btexec.server.store.base import OperationRecord, Store, TreeRecord
from btexec.server.store.writer import StoreWriter
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from btexec.v1.enums import OPERATION_ENDS, short_name
from google.protobuf import any_pb2
from google.protobuf.message import Message

T = TypeVar("T")

log = logging.getLogger(__name__)

ACCEPTED = ex.OPERATION_STATE_ACCEPTED
OP_RUNNING = ex.OPERATION_STATE_RUNNING
SUSPENDED = ex.OPERATION_STATE_SUSPENDED
SUSPENDING = ex.OPERATION_STATE_SUSPENDING
OP_CANCELING = ex.OPERATION_STATE_CANCELING
SUCCEEDED = ex.OPERATION_STATE_SUCCEEDED
FAILED = ex.OPERATION_STATE_FAILED
CANCELED = ex.OPERATION_STATE_CANCELED
ACTIVE = frozenset({OP_RUNNING, SUSPENDING, SUSPENDED, OP_CANCELING})
PRUNE_BATCH = 100  # operations deleted per writer job when retention applies


class ErrorKind(Enum):
    INVALID = "invalid"
    NOT_FOUND = "not_found"
    PRECONDITION = "precondition"
    UNAVAILABLE = "unavailable"
    EXHAUSTED = "exhausted"  # a limit on what clients may pile up (RESOURCE_EXHAUSTED)
    DENIED = "denied"  # not the caller's to control (PERMISSION_DENIED; security/ownership.py)
    # The record cannot hold what happened (DATA_LOSS): retrying, as after UNAVAILABLE, won't help.
    DATA_LOSS = "data_loss"


class OperationError(Exception):
    def __init__(self, kind: ErrorKind, message: str) -> None:
        super().__init__(message)
        self.kind = kind
        self.message = message


def state_name(state: int) -> str:
    return short_name(ex.OperationState, state)


class Operation:
    """One operation while the executive holds it in memory."""

    def __init__(
        self, operation_id: str, compiled: CompiledTree, log_: EventLog, blackboard: Blackboard
    ) -> None:
        self.id = operation_id
        self.name = f"operations/{operation_id}"
        self.compiled = compiled
        self.log = log_
        self.blackboard = blackboard
        self.state: ex.OperationState.ValueType = ACCEPTED
        self.create_time = time.time()
        self.start_time: float | None = None
        self.end_time: float | None = None
        self.execution = 0
        self.failure: Failure | None = None
        self.task: asyncio.Task[None] | None = None
        self.context: ExecutionContext | None = None
        self.done = asyncio.Event()
        self.pristine = _copy(compiled.tree)  # read-only, shared with the store writer
        # The record (DESIGN §10): a state's row goes with the batch of its state event.
        self.pending_row: OperationRecord | None = None  # for the next batch
        self.rows_queued = 0  # rows written on their own (a created operation) ...
        self.rows_done = 0  # ... and how many of those writes have ended
        self.write_failures = 0
        self.record_lost = ""  # why even the end of a failed record could not be written
        self.debug = Debugger(compiled)  # breakpoints, steps, disabled nodes (debugging.py)
        self.creator = ""  # the principal that created it (security/ownership.py)
        # A SUSPENDED execution being ended for a restart from nodes (debug_service.py):
        # answers wait for the next execution to have started, so none tells the gap.
        self.turning: asyncio.Future[None] | None = None

    @property
    def finished(self) -> bool:
        return self.state in OPERATION_ENDS

    def release(self) -> None:
        """The executive forgets it: drop the callbacks that point back at it, so reference
        counting frees it at once. Left as cycles, every forgotten operation waited for a
        full collection, which then freed a thousand of them in one go and held the loop
        for 50-100 ms under load (bench/memory_load.py). An RPC still holding it can read it."""
        self.log.release()
        self.blackboard.on_full = None
        self.context = None
        self.task = None

    def record(self, with_states: bool = True) -> OperationRecord:
        """The operation as kept; node states are rendered only when asked (it costs a copy)."""
        failure = None
        if self.failure is not None:
            failure = _node_failure(self.failure)
        return OperationRecord(
            operation_id=self.id,
            tree=_copy(self.compiled.render()) if with_states else self.pristine,
            state=self.state,
            create_time=self.create_time,
            start_time=self.start_time,
            end_time=self.end_time,
            execution=self.execution,
            last_sequence=self.log.last_sequence,
            failure=failure,
            blackboard_keys=list(self.blackboard),
            creator=self.creator,
        )


def _copy(tree: bt.BehaviorTree) -> bt.BehaviorTree:
    copy = bt.BehaviorTree()
    copy.CopyFrom(tree)
    return copy


def _node_failure(failure: Failure) -> ex.NodeFailure:
    return ex.NodeFailure(
        tree_id=failure.origin_tree,
        node_id=failure.origin_id,
        node_name=failure.origin_name,
        failure_reason=failure.origin_reason or failure.reason,
        failure_message=failure.origin_message or failure.message,
    )


@dataclass(frozen=True)
class Retention:
    """How much of the record to keep: finished operations beyond these are deleted (0 = all)."""

    keep_operations: int = 0
    keep_seconds: float = 0.0
    # Finished operations held in memory; older ones are answered from the record.
    keep_in_memory: int = 100


class OperationManager:
    """Creates, runs and answers for operations; the store keeps the record."""

    def __init__(
        self,
        skills: SkillInvoker,
        resolve: Callable[[any_pb2.Any], Message],
        store: Store,
        limits: Limits | None = None,
        retention: Retention | None = None,
        budget: BudgetLimits | None = None,
    ) -> None:
        self.skills = skills
        self.resolve = resolve
        self.limits = limits or Limits()
        self.retention = retention or Retention()
        self.budget = budget or BudgetLimits()
        self.store = store
        self.writer = StoreWriter(store, self._store_failed)
        self.operations: dict[str, Operation] = {}
        self.trees: TreeSource | None = None  # the registered trees Tasks may call (app.py)

    # -- lifecycle -----------------------------------------------------------

    def _history_reader(self, operation_id: str) -> Callable[[int], Awaitable[list[EventRecord]]]:
        async def read(after: int) -> list[EventRecord]:
            return await asyncio.to_thread(self.store.events, operation_id, after)

        return read

    def compile(self, tree: bt.BehaviorTree) -> CompiledTree:
        """Validate and compile a tree; touches no shared state, so it may run in a thread."""
        from btexec.server.cel.errors import detach
        from btexec.server.compiler import TreeError

        try:
            compiled = compile_tree(tree, self.skills, self.resolve, self.limits, self.trees)
        except TreeError as error:
            detach(error)  # its frames hold the half-compiled tree (34,000 objects for 300 nodes)
            raise OperationError(ErrorKind.INVALID, str(error)) from None
        problem = check_tree(compiled)  # breakpoint and execution_settings decorators
        if problem:
            raise OperationError(ErrorKind.INVALID, problem)
        return compiled

    def create(self, tree: bt.BehaviorTree) -> Operation:
        return self.add(self.compile(tree))

    def add(
        self,
        compiled: CompiledTree,
        operation_id: str = "",
        create_time: float = 0.0,
        creator: str = "",
    ) -> Operation:
        """A new ACCEPTED operation for a compiled tree (on the event loop), created by the
        principal `creator`; an id and creation time are given when one is reloaded from
        the record after a restart."""
        if not operation_id:  # one reloaded after a restart was acknowledged already
            self.check_room(len(compiled.nodes()))
        operation_id = operation_id or uuid.uuid4().hex
        log_ = EventLog(f"operations/{operation_id}", history=self._history_reader(operation_id))
        operation = Operation(
            operation_id,
            compiled,
            log_,
            Blackboard(self.resolve, self.budget.max_blackboard_bytes),
        )
        # The store writer records its events first; the watchers see them once committed.
        log_.recorder = self.writer.recorder(lambda: self._take_row(operation), log_.committed)
        operation.blackboard.on_full = lambda message: self._exhausted(operation, message)
        operation.blackboard.log = operation.log  # every write is an event (events.py)
        if create_time:
            operation.create_time = create_time
        operation.creator = creator
        self.operations[operation_id] = operation
        self._save_row(operation)
        return operation

    # -- the record: nothing is told before it is committed (DESIGN §10) -------

    def _save_row(self, operation: Operation) -> None:
        """The row of an operation that has no event yet (created or reloaded)."""
        operation.rows_queued += 1

        def done() -> None:
            operation.rows_done += 1
            operation.log.notify()

        self.writer.save_operation(operation.record(with_states=False), done)

    @staticmethod
    def _take_row(operation: Operation) -> OperationRecord | None:
        """The row of the last state change, which the log's next batch carries."""
        row, operation.pending_row = operation.pending_row, None
        return row

    async def settled(self, operation: Operation, with_states: bool = True) -> OperationRecord:
        """The operation as the record holds it, for an answer to a client.

        A view taken now (node states included, unless with_states is False, as in lists)
        is returned once every event up to its sequence, and every row queued before it, is
        committed: a crash after the answer cannot take back what it said. If a write fails
        meanwhile, the run ends FAILED and that end is answered once committed; if that
        cannot be recorded either, the answer is DATA_LOSS rather than a state the record
        does not hold.
        """
        if operation.turning is not None:  # a restart from SUSPENDED under way
            await asyncio.wait([operation.turning])  # a cancelled turn ends the wait too
        for _ in range(2):
            view = operation.record(with_states)
            if await self._durable(operation, view.last_sequence, operation.rows_queued):
                return view
            if operation.record_lost:
                break
            await operation.done.wait()  # the failure ends the run (_store_failed)
        raise OperationError(
            ErrorKind.DATA_LOSS,
            f"operation '{operation.id}': {operation.log.broken}; the record keeps its last "
            "committed state (a restarted executive ends it FAILED if that state is a running "
            "one; an operation never started stays ACCEPTED)",
        )

    async def events_durable(self, operation: Operation) -> bool:
        """Until every event the operation has now (its blackboard's writes among them) is
        committed (True), or one of its writes fails (False): what a Blackboard answer
        waits for before it tells a value."""
        return await self._durable(operation, operation.log.last_sequence, 0)

    @staticmethod
    async def _durable(operation: Operation, sequence: int, rows: int) -> bool:
        """Until events up to `sequence` and `rows` rows are committed (True), or a write
        of the operation fails (False)."""
        failures = operation.write_failures
        log_ = operation.log
        while log_.committed_sequence < sequence or operation.rows_done < rows:
            if operation.write_failures != failures or operation.record_lost:
                return False
            await log_.changed()
        return operation.write_failures == failures

    def in_memory(self) -> int:
        """How many operations the executive holds (live ones and the finished ones kept,
        --keep-in-memory): Diagnostics.operations_in_memory."""
        return len(self.operations)

    def live(self) -> list[Operation]:
        """The live operations: those not finished (ACCEPTED, RUNNING, SUSPENDING,
        SUSPENDED or CANCELING), each holding its tree until it ends. --max-live-operations
        counts these, and so does Diagnostics.live_operations (one definition)."""
        return [op for op in self.operations.values() if not op.finished]

    def check_room(self, nodes: int = 0) -> None:
        """Refuse a new operation (of `nodes` nodes, once compiled) while
        --max-live-operations are not finished, or when its nodes would take those of the
        unfinished ones past --max-live-nodes: each holds its tree (about 1.2 KB a node) and
        blackboard in memory until it ends."""
        limits = self.limits
        unfinished = self.live()
        if len(unfinished) >= limits.max_live_operations:
            raise OperationError(
                ErrorKind.EXHAUSTED,
                f"{len(unfinished)} operations are not finished (accepted, running, suspended "
                f"or canceling), the executive's limit (--max-live-operations "
                f"{limits.max_live_operations}); wait for some to end, or cancel or delete them",
            )
        held = sum(len(op.compiled.nodes()) for op in unfinished)
        if nodes and held + nodes > limits.max_live_nodes:
            raise OperationError(
                ErrorKind.EXHAUSTED,
                f"the unfinished operations hold {held} nodes; this tree's {nodes} would pass "
                f"the executive's limit (--max-live-nodes {limits.max_live_nodes}); wait for "
                "some to end, or cancel or delete them",
            )

    def get(self, operation_id: str) -> Operation:
        operation = self.operations.get(operation_id)
        if operation is None:
            raise OperationError(ErrorKind.NOT_FOUND, f"no operation '{operation_id}'")
        return operation

    def start(
        self,
        operation_id: str,
        rerun: bool = False,
        step_wise: bool = False,
        keep_blackboard: bool = False,
    ) -> Operation:
        operation = self.get(operation_id)
        if operation.state in ACTIVE:
            raise OperationError(
                ErrorKind.PRECONDITION,
                f"operation '{operation_id}' is "
                f"{state_name(operation.state)}; it can start only once it "
                "has finished (and then with rerun)",
            )
        if operation.finished and not rerun:
            raise OperationError(
                ErrorKind.PRECONDITION,
                f"operation '{operation_id}' is "
                f"{state_name(operation.state)}; set rerun to run it again "
                "(its blackboard is cleared first)",
            )
        if operation.log.broken:
            raise OperationError(
                ErrorKind.PRECONDITION,
                f"operation '{operation_id}' cannot run again: {operation.log.broken}; "
                "create a new operation",
            )
        operation.compiled.reset()
        if not keep_blackboard:  # a restart from nodes may keep it (debugging.py)
            operation.blackboard.clear()
        operation.failure = None
        operation.end_time = None
        operation.execution += 1
        operation.start_time = time.time()
        operation.done = asyncio.Event()
        operation.log.reopen(operation.execution)
        operation.log.budget = EventBudget(
            self.budget,
            lambda message: self._exhausted(operation, message),
            len(operation.compiled.runtimes),
        )
        context = ExecutionContext(
            operation.name,
            operation.execution,
            operation.blackboard,
            self.skills,
            operation.log,
            lambda held, state: self._held(operation, held, state),
        )
        operation.context = context
        operation.debug.step_wise = step_wise
        operation.debug.over = None
        context.debugger = operation.debug if operation.debug.active() else None
        self._set_state(operation, OP_RUNNING)
        task = operation.task = asyncio.create_task(
            self._run(operation, context), name=f"operation {operation_id}"
        )
        # A cancel that lands before the task's first step never enters _run: finish there;
        # but only this execution (a rerun started meanwhile has a task of its own).
        task.add_done_callback(
            lambda done: self._finish(operation, CANCELED) if operation.task is done else None
        )
        return operation

    async def _run(self, operation: Operation, context: ExecutionContext) -> None:
        final = FAILED
        try:
            failure = await operation.compiled.root.run(context)
            operation.failure = operation.failure or failure  # a budget's failure stays
            final = SUCCEEDED if operation.failure is None else FAILED
        except asyncio.CancelledError:
            # A store failure cancels the run after setting the failure; a user's cancel does not.
            final = FAILED if operation.failure is not None else CANCELED
        except Exception as error:  # a bug: fail the operation, keep the executive
            log.exception("operation %s crashed", operation.id)
            operation.failure = Failure(bt.FAILURE_REASON_UNSPECIFIED, f"internal error: {error!r}")
        # No blackboard checkpoints meanwhile: every write is an event in the record, and a
        # restart rebuilds an interrupted execution's blackboard from them
        # (SqliteStore.recover_interrupted); _finish saves the final one.
        self._finish(operation, final)

    def _finish(self, operation: Operation, final: ex.OperationState.ValueType) -> None:
        """The end of an execution: final state, record, blackboard; once per execution."""
        if operation.finished or operation.done.is_set():
            return
        if final == CANCELED and operation.failure is not None:
            final = FAILED
        operation.end_time = time.time()
        self._set_state(operation, final)
        self.writer.save_blackboard(
            operation.id, operation.execution, operation.blackboard.snapshot()
        )
        operation.done.set()
        self.prune()
        self._trim_memory()

    def _set_state(
        self, operation: Operation, state: ex.OperationState.ValueType, cause: Cause | None = None
    ) -> None:
        operation.state = state
        tree_id, node_id, node_name, message = cause or ("", 0, "", "")  # a breakpoint's node
        reason = bt.FAILURE_REASON_UNSPECIFIED
        if state == FAILED and operation.failure is not None:
            reason = operation.failure.reason
            message = operation.failure.message
        operation.log.emit(
            operation.execution,
            tree_id,
            node_id,
            node_name,
            bt.NODE_STATE_UNSPECIFIED,  # an operation's event: no node state
            bt.NODE_STATE_UNSPECIFIED,
            reason,
            message,
            operation_state=state,
        )
        # Node states are part of the record at the end of a run; meanwhile the events are.
        terminal = state in OPERATION_ENDS
        operation.pending_row = operation.record(with_states=terminal)  # with the event's batch

    def _held(
        self, operation: Operation, context: ExecutionContext, state: ex.OperationState.ValueType
    ) -> None:
        """The context's suspension moved (RUNNING, SUSPENDING, SUSPENDED): only while this
        execution runs, not canceling or done (a late call_soon of an ended one)."""
        live = (OP_RUNNING, SUSPENDING, SUSPENDED)
        if operation.context is context and operation.state in live:
            cause = context.suspend_cause if state != OP_RUNNING else None
            self._set_state(operation, state, cause)

    def cancel(self, operation_id: str, why: str = "") -> Operation:
        """Cancel; `why` goes in the CANCELING event's failure_message (a restart's end)."""
        operation = self.get(operation_id)
        if operation.state not in ACTIVE:
            raise OperationError(
                ErrorKind.PRECONDITION,
                f"operation '{operation_id}' is "
                f"{state_name(operation.state)}; only a running or suspended "
                "operation can be cancelled",
            )
        if operation.state == OP_CANCELING:
            if operation.turning is not None:  # a restart from SUSPENDED not begun: none now
                operation.turning.cancel()
            return operation
        self._set_state(operation, OP_CANCELING, ("", 0, "", why) if why else None)
        assert operation.context is not None and operation.task is not None
        for runtime in operation.compiled.nodes():
            if runtime.state == RUNNING:
                runtime.transition(operation.context, CANCELING)
        operation.task.cancel()
        return operation

    def suspend(self, operation_id: str) -> Operation:
        operation = self.get(operation_id)
        if operation.state != OP_RUNNING:
            raise OperationError(
                ErrorKind.PRECONDITION,
                f"operation '{operation_id}' is "
                f"{state_name(operation.state)}; only a running operation "
                "can be suspended",
            )
        assert operation.context is not None
        operation.context.request_suspend()  # SUSPENDING at once if skills are in flight
        return operation

    def resume(self, operation_id: str, mode: int = 0) -> Operation:
        """Resume; `mode` is a ResumeMode (debugging.py): STEP and NEXT need SUSPENDED."""
        operation = self.get(operation_id)
        context = operation.context
        if mode in (ex.RESUME_MODE_STEP, ex.RESUME_MODE_NEXT) and operation.state != SUSPENDED:
            raise OperationError(
                ErrorKind.PRECONDITION,
                f"operation '{operation_id}' is {state_name(operation.state)}; "
                f"{short_name(ex.ResumeMode, mode)} needs a suspended "
                "operation",
            )
        if operation.state not in (SUSPENDED, SUSPENDING) or context is None:
            if operation.state == OP_RUNNING and context is not None and context.suspend_requested:
                context.suspend_requested = False  # not reached a node boundary yet
                return operation
            raise OperationError(
                ErrorKind.PRECONDITION,
                f"operation '{operation_id}' is "
                f"{state_name(operation.state)}; only a suspended operation "
                "can be resumed",
            )
        operation.debug.resume(mode)
        context.debugger = operation.debug if operation.debug.active() else None
        context.resume()
        return operation

    async def wait(self, operation_id: str, timeout: float | None) -> Operation:
        operation = self.get(operation_id)
        if operation.state == ACCEPTED or operation.finished:
            return operation
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(operation.done.wait(), timeout)
        return operation

    def delete(self, operation_id: str) -> None:
        operation = self.get(operation_id)
        if operation.state in ACTIVE:
            raise OperationError(
                ErrorKind.PRECONDITION,
                f"operation '{operation_id}' is "
                f"{state_name(operation.state)}; cancel it before deleting",
            )
        del self.operations[operation_id]
        operation.log.close_for_good()  # watchers of a never-started operation end
        operation.blackboard.close(f"operation '{operation_id}' was deleted")
        operation.release()
        self.writer.call(Store.delete_operation, operation_id)

    def list(self, states: set[int]) -> list[Operation]:
        return [op for op in self.operations.values() if not states or op.state in states]

    # -- the record, as the services read it ---------------------------------
    # The gRPC handlers ask these (and `settled`, `wait`, the controls above): none of them
    # touches the store or its writer, and the "live or stored?" question is `held`.

    def held(self, operation_id: str) -> Operation | None:
        """The operation while the executive holds it, or None (the record may have it)."""
        return self.operations.get(operation_id)

    async def stored(self, operation_id: str) -> OperationRecord:
        """An operation only the record holds (from before a restart, or past
        --keep-in-memory): NOT_FOUND if the record has none either."""
        record = await store_read(self.store.get_operation, operation_id)
        if record is None:
            raise OperationError(ErrorKind.NOT_FOUND, f"no operation '{operation_id}'")
        return record

    async def recorded(self, operation_id: str) -> bool:
        """Whether the record has a row for the operation."""
        return await store_read(self.store.get_operation, operation_id) is not None

    async def stored_events(
        self, operation_id: str, after_sequence: int
    ) -> builtins.list[EventRecord]:
        """A stored operation's committed events after `after_sequence`."""
        return await store_read(self.store.events, operation_id, after_sequence)

    async def stored_blackboard(self, operation_id: str) -> dict[str, any_pb2.Any]:
        """A stored operation's last saved blackboard."""
        return await store_read(self.store.blackboard, operation_id)

    async def listed(
        self, states: builtins.list[int], limit: int, after_id: str, creator: str | None
    ) -> builtins.list[OperationRecord]:
        """A page of the record in creation order, once every state change queued so far
        is in it (so a live operation's row is not older than what was told)."""
        await self.writer.drain()
        return await store_read(self.store.list_operations, states, limit, after_id, creator)

    async def forget(self, operation_id: str) -> None:
        """DeleteOperation: out of memory (if held) and out of the record, returning once
        the record no longer has it."""
        if operation_id in self.operations:
            self.delete(operation_id)
        else:
            self.writer.call(Store.delete_operation, operation_id)
        await self.writer.drain()

    async def save_tree(self, record: TreeRecord) -> None:
        """RegisterTree's write, in order with the rest; raises what the store raised."""
        await self.writer.submit(Store.save_tree, record)

    async def delete_tree(self, tree_id: str) -> None:
        """DeleteTree's write, in order with the rest; raises what the store raised."""
        await self.writer.submit(Store.delete_tree, tree_id)

    def keep_final_blackboard(self, operation: Operation) -> None:
        """A finished execution's blackboard saved again (after a client's write to it)."""
        self.writer.save_blackboard(
            operation.id, operation.execution, operation.blackboard.snapshot()
        )

    # -- record --------------------------------------------------------------

    def prune(self) -> None:
        """Apply the retention limits: the store deletes (on the writer thread), memory forgets.

        Only finished operations go; whatever is running or not yet started is protected.
        """
        retention = self.retention
        if retention.keep_operations <= 0 and retention.keep_seconds <= 0:
            return
        protect = frozenset(i for i, op in self.operations.items() if not op.finished)
        pruned = self.writer.submit(
            Store.prune, retention.keep_operations, retention.keep_seconds, protect, PRUNE_BATCH
        )
        pruned.add_done_callback(self._pruned)

    def _pruned(self, pruned: asyncio.Future[builtins.list[str]]) -> None:
        if pruned.cancelled():
            return
        error = pruned.exception()
        if error is not None:
            log.error("store job failed: %s", error)
            return
        removed = pruned.result()
        if removed:
            self._forget(removed)
        if len(removed) == PRUNE_BATCH:  # more to go, after whatever was queued meanwhile
            self.prune()

    def _trim_memory(self) -> None:
        """Forget the finished operations beyond --keep-in-memory, oldest end first, once the
        record holds them (a writer job runs after every write queued before it); every RPC
        then answers for them from the record."""
        keep = self.retention.keep_in_memory
        if sum(1 for op in self.operations.values() if op.finished) <= keep:
            return
        self.writer.after(lambda: self._forget_beyond(keep))

    def _forget_beyond(self, keep: int) -> None:
        finished = [op for op in self.operations.values() if op.finished]
        finished.sort(key=lambda op: op.end_time or 0.0)
        # Only operations whose every event is committed and whose record is whole.
        for operation in finished[: max(len(finished) - keep, 0)]:
            if operation.log.closed and not operation.log.broken:
                del self.operations[operation.id]
                operation.release()

    def _forget(self, removed: Iterable[str]) -> None:
        for ident in removed:
            operation = self.operations.get(ident)
            if operation is not None and operation.finished:  # not rerun meanwhile
                del self.operations[ident]
                operation.release()

    def _exhausted(self, operation: Operation, message: str) -> None:
        """A budget (budget.py) ran out: the run stops at its next await and FAILS with
        RESOURCE_EXHAUSTED; a cancel already under way or a finished run is left alone."""
        if operation.finished or operation.state == OP_CANCELING or operation.failure:
            return
        log.warning("failing %s: %s", operation.name, message)
        operation.failure = Failure(bt.FAILURE_REASON_RESOURCE_EXHAUSTED, message)
        if operation.task is not None and not operation.task.done():
            operation.task.cancel()
            if operation.context is not None:  # called from inside the run, mostly
                operation.context.yield_soon()

    def _store_failed(self, operation_name: str, error: Exception) -> None:
        """A write for this operation failed: it cannot go on unrecorded.

        A running operation is stopped and FAILED with the reason; one that had already
        finished but whose last events did not reach the store is FAILED too (its in-memory
        SUCCEEDED would claim more than the record holds). Watchers get every committed
        event, then an error saying the record stops there. The FAILED end is numbered on
        from the last committed event and written with its row; if that write fails too,
        `settled` answers DATA_LOSS and a restart ends the operation in the record.
        """
        operation = self.operations.get(operation_name.removeprefix("operations/"))
        if operation is None:
            return
        operation.write_failures += 1
        operation.log.notify()  # answers waiting for a commit stop waiting
        message = f"the executive could not record the operation: {error}"
        if operation.log.broken:  # its end could not be recorded either
            operation.record_lost = message
            return
        log.error("failing %s: %s", operation_name, message)
        # Events after the last commit are dropped and numbered again from there, so the
        # run's end can still be recorded without a gap (with its row, as always).
        operation.log.break_record(message)
        operation.pending_row = None
        self.writer.resume(operation.name)
        if operation.finished and operation.log.closed:
            return  # its whole record was committed before this write failed
        operation.failure = Failure(bt.FAILURE_REASON_UNSPECIFIED, message)
        if operation.task is not None and not operation.task.done():
            operation.task.cancel()
        else:
            operation.end_time = time.time()
            self._set_state(operation, FAILED)
            operation.done.set()

    async def close(self) -> None:
        for operation in list(self.operations.values()):
            if operation.task is not None and not operation.task.done():
                operation.task.cancel()
                await asyncio.gather(operation.task, return_exceptions=True)
        await self.writer.close()


__all__ = ["ErrorKind", "Operation", "OperationError", "OperationManager", "Retention"]


async def store_read(read: Callable[..., T], *args: Any) -> T:
    """A read of the record, off the event loop; a store failure is UNAVAILABLE, never UNKNOWN."""
    try:
        return await asyncio.to_thread(read, *args)
    except OperationError:
        raise
    except Exception as error:
        raise OperationError(ErrorKind.UNAVAILABLE, f"the record cannot be read: {error}") from None

"""One operation on the executive: its state, its events, waiting for it, steering it.

Waiting follows the operation's event stream (pushed events, no polling;
WatchOperationBatches, else WatchOperation: btexec.client.watching). The stream ends
after the execution's last event; if the connection drops, the client
reconnects with after_sequence set to the last event it saw, so it loses
nothing and sees nothing twice.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from typing import Any, Self

import grpc
from btexec.client.blackboard import Blackboard, ValueRef
from btexec.client.connection import Connection
from btexec.client.debugging import OperationDebugging, ResumeMode
from btexec.client.errors import (
    BtexecError,
    ExecutionCanceled,
    ExecutionFailed,
    ExecutiveUnavailable,
    Timeout,
    rejected,
)
from btexec.client.ids import same_tree_children
from btexec.client.progress import event_line
from btexec.client.replay import Replay, replay
from btexec.client.states import TERMINAL, FailureReason, OperationState, name_of
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import executive_pb2
from google.longrunning import operations_pb2

# How long the client keeps reconnecting a watch while the executive is unreachable.
RECONNECT_WINDOW = 30.0


class Operation(OperationDebugging):
    """An operation: ``state``, ``done``, ``tree`` (with node states), ``events`` seen."""

    def __init__(self, connection: Connection, proto: operations_pb2.Operation) -> None:
        self._connection = connection
        self.proto = proto
        self.name = proto.name
        self.events: list[executive_pb2.NodeStateEvent] = []
        self._last_sequence = 0
        self._lock = threading.Lock()
        self.progress_thread: threading.Thread | None = None
        self._metadata: tuple[operations_pb2.Operation, executive_pb2.RunMetadata] | None = None

    # --- what it is ------------------------------------------------------------------------

    @property
    def metadata(self) -> executive_pb2.RunMetadata:
        """The run metadata of the latest proto (unpacked once per proto)."""
        cached = self._metadata
        if cached is not None and cached[0] is self.proto:
            return cached[1]
        metadata = executive_pb2.RunMetadata()
        if self.proto.HasField("metadata"):
            self.proto.metadata.Unpack(metadata)
        self._metadata = (self.proto, metadata)
        return metadata

    @property
    def state(self) -> OperationState:
        try:
            return OperationState(self.metadata.state)
        except ValueError:
            return OperationState.UNSPECIFIED

    @property
    def done(self) -> bool:
        return bool(self.proto.done)

    @property
    def tree(self) -> bt_pb2.BehaviorTree:
        """The tree with each node's state, failure reason and message (as of update())."""
        return self.metadata.behavior_tree

    @property
    def failure(self) -> executive_pb2.NodeFailure | None:
        """Where and why a failed run failed, from the error's NodeFailure detail."""
        if not self.proto.HasField("error"):
            return None
        for detail in self.proto.error.details:
            if detail.Is(executive_pb2.NodeFailure.DESCRIPTOR):
                failure = executive_pb2.NodeFailure()
                detail.Unpack(failure)
                return failure
        return None

    @property
    def blackboard(self) -> Blackboard:
        return Blackboard(
            self._connection.blackboard,
            self.name,
            self._connection.registry,
            self._connection.rpc_timeout,
        )

    def nodes(self) -> Iterator[tuple[str, bt_pb2.Node]]:
        """Every (tree_id, node) of the tree, subtrees and subtree conditions included."""
        yield from _nodes(self.tree)

    def find_nodes(self, name: str) -> list[bt_pb2.Node]:
        """The nodes of that name (as of update()), to read their state."""
        return [node for _, node in self.nodes() if node.name == name]

    def __repr__(self) -> str:
        return f"<Operation {self.name} {self.state}>"

    # --- talking to the executive ----------------------------------------------------------

    def update(self) -> Self:
        """Fetch the operation again (GetOperation)."""
        self.proto = self._connection.call(
            "GetOperation",
            self._connection.executive.GetOperation,
            executive_pb2.GetOperationRequest(name=self.name),
        )
        return self

    def wait(
        self,
        timeout: float | None = None,
        *,
        show_progress: bool = False,
        return_on_suspend: bool = True,
        refresh: bool = True,
    ) -> Self:
        """Follow the events until the execution ends (or is suspended, by default).

        Success (or suspension) returns the operation; failure raises ExecutionFailed
        naming the failing node; cancellation raises ExecutionCanceled; the timeout
        raises Timeout and leaves the operation running. ``refresh=False`` trusts the state
        the operation already holds (it was just returned by StartOperation): one call less.
        """
        self._wait(timeout, show_progress, return_on_suspend, refresh)
        return self._outcome()

    def print_progress_in_background(self) -> threading.Thread:
        """Print each state change from a daemon thread until the execution ends."""

        def follow() -> None:
            try:
                self._wait(None, True, return_on_suspend=False)
            except BtexecError as error:
                print(f"progress of {self.name} stopped: {error}", flush=True)

        thread = threading.Thread(target=follow, name=f"progress {self.name}", daemon=True)
        self.progress_thread = thread
        thread.start()
        return thread

    def cancel(self, *, wait: bool = True, timeout: float | None = None) -> Self:
        """Cancel the execution (in-flight skill calls too); by default wait until it ended."""
        self.proto = self._connection.call(
            "CancelOperation",
            self._connection.executive.CancelOperation,
            executive_pb2.CancelOperationRequest(name=self.name),
        )
        if wait:
            self._wait(timeout, False, return_on_suspend=False)
        return self

    def suspend(self) -> Self:
        """Suspend at the next node boundary (returns at once; wait() returns when it is)."""
        self.proto = self._connection.call(
            "SuspendOperation",
            self._connection.executive.SuspendOperation,
            executive_pb2.SuspendOperationRequest(name=self.name),
        )
        return self

    def resume(self, mode: ResumeMode | None = None) -> Self:
        """Resume a suspended execution (returns at once; wait() follows it); mode STEP or
        NEXT steps (docs/debugging.md), CONTINUE ends step-wise mode, None keeps it."""
        self.proto = self._connection.call(
            "ResumeOperation",
            self._connection.executive.ResumeOperation,
            executive_pb2.ResumeOperationRequest(
                name=self.name,
                mode=executive_pb2.ResumeMode.ValueType(mode or 0),  # a client ResumeMode
            ),
        )
        return self

    def rerun(
        self,
        *,
        wait: bool = True,
        show_progress: bool = False,
        timeout: float | None = None,
        keep_blackboard: bool = False,
        step_wise: bool = False,
    ) -> Self:
        """Run a finished operation again from the top; its blackboard is cleared first
        unless keep_blackboard (restart_from starts from given nodes instead)."""
        self.proto = self._connection.call(
            "StartOperation",
            self._connection.executive.StartOperation,
            executive_pb2.StartOperationRequest(
                name=self.name,
                rerun=True,
                keep_blackboard=keep_blackboard,
                execution_mode=executive_pb2.EXECUTION_MODE_STEP_WISE
                if step_wise
                else executive_pb2.EXECUTION_MODE_UNSPECIFIED,
            ),
        )
        return self.wait(timeout, show_progress=show_progress) if wait else self

    def get_value(self, value: ValueRef) -> Any:
        return self.blackboard.get_value(value)

    def is_available(self, value: ValueRef) -> bool:
        return self.blackboard.is_available(value)

    def await_value(self, value: ValueRef, *, timeout: float | None = None) -> None:
        self.blackboard.await_value(value, timeout=timeout)

    def history(self, until: int | None = None) -> list[executive_pb2.NodeStateEvent]:
        """The events of the current (or last) execution, up to sequence `until` (to its
        end when None: for a live one, that waits until it ends). Node state changes and
        blackboard writes, in order."""
        events: list[executive_pb2.NodeStateEvent] = []
        stream = self._connection.watching.events(self.name)
        try:
            for event in stream:
                if until is not None and event.sequence > until:
                    break
                events.append(event)
                if until is not None and event.sequence >= until:
                    break
        except grpc.RpcError as error:
            raise rejected("WatchOperation", error) from None
        finally:
            stream.cancel()
        return events

    def replay(self, sequence: int | None = None) -> Replay:
        """The operation as it stood after event `sequence` of its current (or last)
        execution: ``.node_states`` ((tree_id, node_id) -> NodeState) and ``.values``
        (blackboard key -> Any), rebuilt from its events (btexec.client.replay)."""
        return replay(self.history(sequence), sequence)

    # --- following the event stream --------------------------------------------------------

    def _wait(
        self,
        timeout: float | None,
        show_progress: bool,
        return_on_suspend: bool,
        refresh: bool = True,
    ) -> None:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            if refresh:
                self.update()
            state = self.state
            history_end = self.metadata.last_sequence
            if state in TERMINAL:
                if show_progress and self._last_sequence < history_end:
                    self._follow(deadline, show_progress, None)
                return
            if return_on_suspend and state == OperationState.SUSPENDED:
                if show_progress and self._last_sequence < history_end:
                    self._follow(deadline, show_progress, None, stop_at=history_end)
                return
            seen = self._last_sequence
            before = self.proto
            suspended = self._follow(
                deadline, show_progress, history_end if return_on_suspend else None
            )
            if suspended:
                self.update()
                return
            # The stream's last message may have brought the operation as it ended
            # (with_operation): then it is read without a GetOperation.
            refresh = self.proto is before
            if self._last_sequence == seen and (refresh or self.state not in TERMINAL):
                # The stream ended without news while the operation is not done (the
                # executive closed it): do not spin.
                self._sleep(0.2, deadline)

    def _follow(
        self,
        deadline: float | None,
        show_progress: bool,
        suspend_after: int | None,
        stop_at: int | None = None,
    ) -> bool:
        """Read events until the stream ends (False), or a suspension after suspend_after
        or the event numbered stop_at (True)."""
        unavailable_since: float | None = None
        delay = 0.05
        tree = self.tree
        kinds: dict[tuple[str, int], str] = (
            {(tree_id, node.id): node.WhichOneof("kind") or "" for tree_id, node in _nodes(tree)}
            if show_progress
            else {}
        )
        while True:
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                raise self._timeout()
            stream = self._connection.watching.events(
                self.name, self._last_sequence, timeout=remaining, with_operation=True
            )
            try:
                for event in stream:
                    unavailable_since = None
                    self._record(event, show_progress, tree.tree_id, kinds)
                    if stop_at is not None and event.sequence >= stop_at:
                        stream.cancel()
                        return True
                    if (
                        suspend_after is not None
                        and event.operation_state == executive_pb2.OPERATION_STATE_SUSPENDED
                        and event.sequence > suspend_after
                    ):
                        stream.cancel()
                        return True
                if stream.operation is not None:  # how it ended, no GetOperation needed
                    self.proto = stream.operation
                return False
            except grpc.RpcError as error:
                code = error.code()
                if code == grpc.StatusCode.DEADLINE_EXCEEDED:
                    raise self._timeout() from None
                if code != grpc.StatusCode.UNAVAILABLE:
                    raise rejected("WatchOperation", error) from None
                now = time.monotonic()
                unavailable_since = unavailable_since or now
                if now - unavailable_since > RECONNECT_WINDOW:
                    raise ExecutiveUnavailable(
                        "WatchOperation",
                        code,
                        f"the executive stayed unreachable for {RECONNECT_WINDOW:.0f} s while "
                        f"following {self.name}: {error.details()}",
                    ) from None
                self._sleep(delay, deadline)
                delay = min(delay * 2, 1.0)

    def _record(
        self,
        event: executive_pb2.NodeStateEvent,
        show_progress: bool,
        root_tree_id: str,
        kinds: dict[tuple[str, int], str],
    ) -> None:
        with self._lock:
            if event.sequence <= self._last_sequence:
                return
            self._last_sequence = event.sequence
            self.events.append(event)
        if show_progress:
            kind = kinds.get((event.tree_id, event.node_id), "")
            print(event_line(event, root_tree_id, kind=kind), flush=True)

    def _sleep(self, seconds: float, deadline: float | None) -> None:
        if deadline is not None:
            seconds = min(seconds, max(deadline - time.monotonic(), 0.0))
        time.sleep(seconds)

    def _timeout(self) -> Timeout:
        return Timeout(
            f"operation {self.name} did not end in time; it is still {self.state} "
            "(cancel() stops it)"
        )

    def _outcome(self) -> Self:
        state = self.state
        if state == OperationState.FAILED:
            failure = self.failure
            raise ExecutionFailed(self._failure_text(failure), self, failure)
        if state == OperationState.CANCELED:
            raise ExecutionCanceled(f"operation {self.name} was canceled", self)
        return self

    def _failure_text(self, failure: executive_pb2.NodeFailure | None) -> str:
        if failure is None:
            message = self.proto.error.message or "no reason given"
            return f"operation {self.name} failed: {message}"
        node = f"node {failure.node_name!r} (id {failure.node_id}"
        node += f", tree {failure.tree_id})" if failure.tree_id else ")"
        reason = name_of(FailureReason, self._reason_at(failure))
        text = f"operation {self.name} failed at {node}: {reason}"
        return text + (f": {failure.failure_message}" if failure.failure_message else "")

    def _reason_at(self, failure: executive_pb2.NodeFailure) -> int:
        """The failing node's own reason from the tree, where it differs from the summary's."""
        for tree_id, node in self.nodes():
            if tree_id == failure.tree_id and node.id == failure.node_id and node.failure_reason:
                return int(node.failure_reason)
        return int(failure.failure_reason)


def _nodes(tree: bt_pb2.BehaviorTree) -> Iterator[tuple[str, bt_pb2.Node]]:
    stack: list[tuple[str, bt_pb2.Node]] = (
        [(tree.tree_id, tree.root)] if tree.HasField("root") else []
    )
    while stack:
        tree_id, node = stack.pop()
        yield tree_id, node
        children: list[tuple[str, bt_pb2.Node]] = []
        if node.HasField("decorators") and node.decorators.HasField("condition"):
            children += _condition_trees(node.decorators.condition)
        kind = node.WhichOneof("kind")
        if kind == "sub_tree":
            sub = node.sub_tree.tree
            children += [(sub.tree_id, sub.root)]
        elif kind == "task" and node.task.HasField("called_tree"):  # a registered tree's copy
            sub = node.task.called_tree
            children += [(sub.tree_id, sub.root)]
        else:
            children += [(tree_id, child) for child in same_tree_children(node)]
            for condition in _node_conditions(node):
                children += _condition_trees(condition)
        stack.extend(reversed(children))


def _node_conditions(node: bt_pb2.Node) -> list[bt_pb2.Condition]:
    kind = node.WhichOneof("kind")
    if kind == "selector":
        return [branch.condition for branch in node.selector.branches]
    if kind == "fallback":
        return [attempt.condition for attempt in node.fallback.tries]
    if kind == "loop" and node.loop.HasField("while"):
        return [getattr(node.loop, "while")]
    if kind == "branch":
        return [getattr(node.branch, "if")]
    return []


def _condition_trees(condition: bt_pb2.Condition) -> list[tuple[str, bt_pb2.Node]]:
    kind = condition.WhichOneof("kind")
    if kind == "behavior_tree":
        tree = condition.behavior_tree
        return [(tree.tree_id, tree.root)]
    if kind in ("all_of", "any_of"):
        compound = getattr(condition, kind)
        return [pair for item in compound.conditions for pair in _condition_trees(item)]
    if kind == "not":
        return _condition_trees(getattr(condition, "not"))
    return []

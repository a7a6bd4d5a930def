"""A debugging session over the wire: start, read events up to each suspension, resume.

Events are compacted to tuples a test compares whole: ("op", STATE, node name, why) for the
operation's, (node name, STATE) for a node's (blackboard-write events are left out).
"""

from __future__ import annotations

from collections.abc import Iterator

from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.protobuf.message import Message

from tests.integration.conftest import Cell

Event = tuple[str, ...]
TERMINAL = {ex.OPERATION_STATE_SUCCEEDED, ex.OPERATION_STATE_FAILED, ex.OPERATION_STATE_CANCELED}


def compact(event: ex.NodeStateEvent) -> Event | None:
    if event.operation_state:
        state = ex.OperationState.Name(event.operation_state).removeprefix("OPERATION_STATE_")
        if event.operation_state in (ex.OPERATION_STATE_SUSPENDING, ex.OPERATION_STATE_SUSPENDED):
            return ("op", state, event.node_name, event.failure_message)
        if event.operation_state == ex.OPERATION_STATE_CANCELING and event.failure_message:
            return ("op", state, event.failure_message)  # why, e.g. a restart's end
        return ("op", state)
    if not event.new_state:
        return None  # a blackboard write
    state = bt.NodeState.Name(event.new_state).removeprefix("NODE_STATE_")
    if event.failure_reason == bt.FAILURE_REASON_DISABLED:
        return (event.node_name, state, "DISABLED")
    return (event.node_name, state)


class Session:
    """One operation being debugged, with one watch stream read step by step."""

    def __init__(self, cell: Cell, tree: bt.BehaviorTree) -> None:
        self.cell = cell
        self.name = cell.ops.CreateOperation(ex.CreateOperationRequest(behavior_tree=tree)).name
        self._stream: Iterator[ex.NodeStateEvent] | None = None
        self.executions: set[int] = set()  # the execution numbers of the events read

    def start(self, step_wise: bool = False) -> None:
        mode = ex.EXECUTION_MODE_STEP_WISE if step_wise else ex.EXECUTION_MODE_UNSPECIFIED
        self.cell.ops.StartOperation(ex.StartOperationRequest(name=self.name, execution_mode=mode))
        self._stream = iter(self.cell.ops.WatchOperation(ex.WatchOperationRequest(name=self.name)))

    def restart(
        self, *nodes: tuple[str, int], keep_blackboard: bool = True, follow: bool = True
    ) -> ex.RunMetadata:
        """Start again from the nodes (recovery_nodes); the answer's metadata. With follow,
        the stream follows the new execution; without, the one it followed goes on (a
        suspended execution's end, when restarting from SUSPENDED)."""
        request = ex.StartOperationRequest(name=self.name, keep_blackboard=keep_blackboard)
        for tree_id, node_id in nodes:
            request.recovery_nodes.add(tree_id=tree_id, node_id=node_id)
        answer = self.cell.ops.StartOperation(request)
        if follow:
            self.follow()
        metadata = ex.RunMetadata()
        answer.metadata.Unpack(metadata)
        return metadata

    def follow(self) -> None:
        """Watch the current execution from its first event."""
        self._stream = iter(self.cell.ops.WatchOperation(ex.WatchOperationRequest(name=self.name)))

    def until_stop(self) -> list[Event]:
        """Events up to and including the next SUSPENDED or terminal operation event."""
        assert self._stream is not None
        seen: list[Event] = []
        for event in self._stream:
            item = compact(event)
            if item is None:
                continue
            seen.append(item)
            self.executions.add(event.execution)
            if event.operation_state == ex.OPERATION_STATE_SUSPENDED or (
                event.operation_state in TERMINAL
            ):
                return seen
        raise AssertionError(f"stream ended without a stop after {seen}")

    def until(self, name: str, state: str) -> list[Event]:
        """Events up to and including the node `name` reaching `state`."""
        assert self._stream is not None
        seen: list[Event] = []
        for event in self._stream:
            item = compact(event)
            if item is None:
                continue
            seen.append(item)
            if item[:2] == (name, state):
                return seen
        raise AssertionError(f"{name} never reached {state}: {seen}")

    def resume(self, mode: int = ex.RESUME_MODE_UNSPECIFIED) -> None:
        request = ex.ResumeOperationRequest(name=self.name, mode=mode)  # type: ignore[arg-type]
        self.cell.ops.ResumeOperation(request)

    def add_breakpoint(self, tree_id: str, node_id: int, kind: int) -> None:
        point = bt.Breakpoint(tree_id=tree_id, node_id=node_id, type=kind)  # type: ignore[arg-type]
        self.cell.ops.CreateBreakpoint(ex.CreateBreakpointRequest(name=self.name, breakpoint=point))

    def states(self) -> dict[str, int]:
        """Each named node's state as GetOperation tells it."""
        found: dict[str, int] = {}
        stack = [self.metadata().behavior_tree.root]
        while stack:
            node = stack.pop()
            found[node.name] = node.state
            for field, value in node.ListFields():
                stack.extend(_nodes_in(value, field.is_repeated))
        return found

    def metadata(self) -> ex.RunMetadata:
        metadata = ex.RunMetadata()
        self.cell.ops.GetOperation(ex.GetOperationRequest(name=self.name)).metadata.Unpack(metadata)
        return metadata


def _nodes_in(value: object, repeated: bool) -> list[bt.Node]:
    """The nodes held by one field of a node, at any depth (children, do, a subtree root)."""
    found: list[bt.Node] = []
    stack = list(value) if repeated else [value]  # type: ignore[call-overload]
    while stack:
        item = stack.pop()
        if isinstance(item, bt.Node):
            found.append(item)
        elif isinstance(item, Message):
            for field, inner in item.ListFields():
                if field.message_type is not None:
                    if field.is_repeated:
                        stack.extend(inner)
                    else:
                        stack.append(inner)
    return found

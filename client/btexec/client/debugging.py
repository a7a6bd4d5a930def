"""Debugging in the client: breakpoints and execution settings on nodes, step-wise runs.

``node.set_breakpoint(BT.BreakpointType.BEFORE)`` and ``node.disable_execution(result_state=
BT.DisabledResultState.FAILED)`` travel with the tree (its decorators, so tree files carry
them too); ``operation.add_breakpoint(node, BT.BreakpointType.AFTER)``,
``operation.disable_node(node)`` and ``operation.resume(mode=BT.ResumeMode.STEP)`` act on a
live operation; ``executive.run(tree, step_wise=True)`` stops before every node. The rules
are in docs/debugging.md.
"""

from __future__ import annotations

import enum
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Union

from btexec.client.choices import choice
from btexec.client.errors import InvalidRequest
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import executive_pb2
from google.longrunning import operations_pb2

if TYPE_CHECKING:
    from btexec.client.connection import Connection
    from btexec.client.nodes import Node


NodeRef = Union["Node", bt_pb2.Node, str, tuple[str, int]]
"""A node of an operation: the builder's node, its message, its unique name, or (tree_id,
node_id)."""


def restart_nodes(
    start_node: NodeRef | None, recover_from_nodes: Sequence[NodeRef]
) -> list[NodeRef]:
    """The nodes executive.run restarts from: start_node (the issue's name) or
    recover_from_nodes (Flowstate's), not both."""
    if start_node is not None and recover_from_nodes:
        raise InvalidRequest.before_sending(
            "give start_node or recover_from_nodes, not both (start_node is one of them)", "run"
        )
    return [start_node] if start_node is not None else list(recover_from_nodes)


class BreakpointType(enum.IntEnum):
    """Where a breakpoint stops: BEFORE (once SELECTED) or AFTER (once terminal)."""

    BEFORE = bt_pb2.BREAKPOINT_TYPE_BEFORE
    AFTER = bt_pb2.BREAKPOINT_TYPE_AFTER


class NodeExecutionMode(enum.IntEnum):
    NORMAL = bt_pb2.ExecutionSettings.MODE_NORMAL
    DISABLED = bt_pb2.ExecutionSettings.MODE_DISABLED


class DisabledResultState(enum.IntEnum):
    """The state a disabled node ends in; None (unset): the one that lets its parent move
    on (FAILED in a Fallback, SUCCEEDED elsewhere)."""

    SUCCEEDED = bt_pb2.ExecutionSettings.DISABLED_RESULT_STATE_SUCCEEDED
    FAILED = bt_pb2.ExecutionSettings.DISABLED_RESULT_STATE_FAILED


class ResumeMode(enum.IntEnum):
    """How a resume goes on: CONTINUE (normal mode), STEP (to the next node), NEXT (to the
    next node outside the subtree of the node it stopped at)."""

    CONTINUE = executive_pb2.RESUME_MODE_CONTINUE
    STEP = executive_pb2.RESUME_MODE_STEP
    NEXT = executive_pb2.RESUME_MODE_NEXT


def breakpoint_type(
    value: BreakpointType | str | None, where: str
) -> bt_pb2.BreakpointType.ValueType:
    """A breakpoint type from the enum or its name ("before", "after"); 0 for None."""
    if value is None:
        return bt_pb2.BREAKPOINT_TYPE_UNSPECIFIED
    value = choice(BreakpointType, value, f"{where}: breakpoint type")
    if isinstance(value, BreakpointType):
        return bt_pb2.BreakpointType.ValueType(value)
    raise TypeError(f"{where}: a breakpoint type is BT.BreakpointType, not {value!r}")


def execution_settings(
    disabled: bool, result_state: DisabledResultState | str | None, where: str
) -> bt_pb2.ExecutionSettings:
    settings = bt_pb2.ExecutionSettings(
        mode=bt_pb2.ExecutionSettings.MODE_DISABLED
        if disabled
        else bt_pb2.ExecutionSettings.MODE_NORMAL
    )
    if result_state is None:
        return settings
    result_state = choice(DisabledResultState, result_state, f"{where}: result state")
    if not isinstance(result_state, DisabledResultState):
        raise TypeError(f"{where}: a result state is BT.DisabledResultState, not {result_state!r}")
    settings.disabled_result_state = bt_pb2.ExecutionSettings.DisabledResultState.ValueType(
        result_state
    )
    return settings


class NodeDebug:
    """A client node's breakpoint and execution settings, written into its decorators."""

    __slots__ = ("breakpoint", "settings")

    def __init__(self) -> None:
        self.breakpoint: bt_pb2.BreakpointType.ValueType = bt_pb2.BREAKPOINT_TYPE_UNSPECIFIED
        self.settings: bt_pb2.ExecutionSettings | None = None

    def fill(self, decorators: bt_pb2.Decorators) -> None:
        if self.breakpoint:
            decorators.breakpoint = self.breakpoint
        if self.settings is not None:
            decorators.execution_settings.CopyFrom(self.settings)


class OperationDebugging:
    """The debugging calls of an Operation (mixed into btexec.client.operation.Operation):
    run-time breakpoints and execution settings, by node. A node is named by a client node
    (its node_id, else its name), a bt_pb2.Node of this operation's tree, a unique name, or
    (tree_id, node_id)."""

    name: str
    proto: operations_pb2.Operation
    _connection: Connection

    def nodes(self) -> Iterator[tuple[str, bt_pb2.Node]]:  # Operation's
        raise NotImplementedError

    def identify(self, node: Node | bt_pb2.Node | str | tuple[str, int]) -> tuple[str, int]:
        """(tree_id, node_id) of a node of this operation's tree."""
        if isinstance(node, tuple):
            return node
        if isinstance(node, bt_pb2.Node):
            matches = [(tree, n.id) for tree, n in self.nodes() if n is node or n == node]
        else:
            node_id = getattr(node, "node_id", None)
            name = node if isinstance(node, str) else getattr(node, "name", None)
            matches = [
                (tree, n.id)
                for tree, n in self.nodes()
                if (node_id and n.id == node_id) or (not node_id and name and n.name == name)
            ]
        if len(matches) != 1:
            found = "no node" if not matches else f"{len(matches)} nodes"
            raise InvalidRequest.before_sending(
                f"{found} of operation {self.name} match {node!r}; name it by (tree_id, node_id)",
                "identify",
            )
        return matches[0]

    def add_breakpoint(
        self, node: Node | bt_pb2.Node | str | tuple[str, int], type: BreakpointType | str
    ) -> bt_pb2.Breakpoint:
        """A run-time breakpoint (it stays for reruns)."""
        point = self._breakpoint(node, type)
        return self._connection.call(
            "CreateBreakpoint",
            self._connection.executive.CreateBreakpoint,
            executive_pb2.CreateBreakpointRequest(name=self.name, breakpoint=point),
        )

    def delete_breakpoint(
        self, node: Node | bt_pb2.Node | str | tuple[str, int], type: BreakpointType | str
    ) -> None:
        point = self._breakpoint(node, type)
        self._connection.call(
            "DeleteBreakpoint",
            self._connection.executive.DeleteBreakpoint,
            executive_pb2.DeleteBreakpointRequest(name=self.name, breakpoint=point),
        )

    def breakpoints(self) -> list[bt_pb2.Breakpoint]:
        """Run-time breakpoints, then the decorators'."""
        response = self._connection.call(
            "ListBreakpoints",
            self._connection.executive.ListBreakpoints,
            executive_pb2.ListBreakpointsRequest(name=self.name),
        )
        return list(response.breakpoints)

    def delete_all_breakpoints(self) -> None:
        self._connection.call(
            "DeleteAllBreakpoints",
            self._connection.executive.DeleteAllBreakpoints,
            executive_pb2.DeleteAllBreakpointsRequest(name=self.name),
        )

    def restart_from(
        self,
        *nodes: Node | bt_pb2.Node | str | tuple[str, int],
        keep_blackboard: bool = True,
        step_wise: bool = False,
    ) -> executive_pb2.StartOperationRequest:
        """Start this finished or suspended operation again from the nodes (Flowstate's
        recovery_nodes, at most one per Parallel branch): what comes before them counts as
        done, Retry and Loop counters are set as they stood; a suspended execution is ended
        CANCELED first. Returns the request sent (wait() follows)."""
        request = executive_pb2.StartOperationRequest(
            name=self.name,
            keep_blackboard=keep_blackboard,
            execution_mode=executive_pb2.EXECUTION_MODE_STEP_WISE
            if step_wise
            else executive_pb2.EXECUTION_MODE_UNSPECIFIED,
        )
        for node in nodes:
            tree_id, node_id = self.identify(node)
            request.recovery_nodes.add(tree_id=tree_id, node_id=node_id)
        self.proto = self._connection.call(
            "StartOperation", self._connection.executive.StartOperation, request
        )
        return request

    def disable_node(
        self,
        node: Node | bt_pb2.Node | str | tuple[str, int],
        result_state: DisabledResultState | str | None = None,
    ) -> None:
        """Skip a node that is not running now, from the next time it is selected."""
        self._settings(node, execution_settings(True, result_state, "disable_node"))

    def enable_node(self, node: Node | bt_pb2.Node | str | tuple[str, int]) -> None:
        self._settings(node, execution_settings(False, None, "enable_node"))

    def _settings(
        self, node: Node | bt_pb2.Node | str | tuple[str, int], settings: bt_pb2.ExecutionSettings
    ) -> None:
        tree_id, node_id = self.identify(node)
        self._connection.call(
            "SetNodeExecutionSettings",
            self._connection.executive.SetNodeExecutionSettings,
            executive_pb2.SetNodeExecutionSettingsRequest(
                name=self.name, tree_id=tree_id, node_id=node_id, execution_settings=settings
            ),
        )

    def _breakpoint(
        self, node: Node | bt_pb2.Node | str | tuple[str, int], type: BreakpointType | str
    ) -> bt_pb2.Breakpoint:
        tree_id, node_id = self.identify(node)
        kind = breakpoint_type(type, "add_breakpoint")
        return bt_pb2.Breakpoint(tree_id=tree_id, node_id=node_id, type=kind)

"""The executive as a notebook sees it: run a tree, follow it, read its blackboard.

``run`` creates and starts an operation and follows its event stream to the
end; ``run_async`` returns once it has started. The blackboard helpers and
cancel/suspend/resume act on the latest operation this object started.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Unpack

import grpc
from btexec.client.blackboard import ValueRef
from btexec.client.call_site import named
from btexec.client.connection import Connection
from btexec.client.debugging import NodeRef, restart_nodes
from btexec.client.depth import check_request
from btexec.client.descriptors import ProtoRegistry
from btexec.client.errors import InvalidRequest, NoOperation
from btexec.client.operation import Operation
from btexec.client.states import OperationState
from btexec.client.tree import as_tree
from btexec.client.trees import RegisterOptions, TreeRegistry
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import executive_pb2
from btexec.v1 import tree_registry_pb2 as tr_pb2
from google.longrunning import operations_pb2


class Executive:
    """Runs trees on one executive."""

    def __init__(
        self,
        channel: grpc.Channel,
        registry: ProtoRegistry | None = None,
        *,
        rpc_timeout: float = 30.0,
    ) -> None:
        self._connection = Connection.on(
            channel, registry if registry is not None else ProtoRegistry(), rpc_timeout
        )
        self._operation: Operation | None = None
        self.trees = TreeRegistry(channel, rpc_timeout)  # registered trees (docs/trees.md)

    def run(
        self,
        tree: object,
        *,
        show_progress: bool = False,
        timeout: float | None = None,
        step_wise: bool = False,
        start_node: NodeRef | None = None,
        recover_from_nodes: Sequence[NodeRef] = (),
        keep_blackboard: bool | None = None,
    ) -> Operation:
        """Run a tree, node, skill instance or list (a Sequence) and wait for its end.

        Given an Operation (or None: the latest one this object started) instead, run that
        operation again: from ``start_node`` (or Flowstate's ``recover_from_nodes``, at most
        one per Parallel branch), keeping its blackboard unless keep_blackboard=False; or,
        with neither, from the top (its blackboard cleared unless keep_blackboard=True).
        docs/debugging.md says how this differs from Flowstate's start_node.

        Returns the operation on success (or when a Debug node suspends it); raises
        ExecutionFailed naming the failing node and its message on failure.
        """
        operation = self.run_async(
            tree,
            step_wise=step_wise,
            start_node=start_node,
            recover_from_nodes=recover_from_nodes,
            keep_blackboard=keep_blackboard,
        )
        return operation.wait(timeout, show_progress=show_progress, refresh=False)

    def run_async(
        self,
        tree: object,
        *,
        show_progress: bool = False,
        step_wise: bool = False,
        start_node: NodeRef | None = None,
        recover_from_nodes: Sequence[NodeRef] = (),
        keep_blackboard: bool | None = None,
    ) -> Operation:
        """Create and start an operation; return it once it has started (run() has the
        restart arguments).

        With step_wise it suspends before every node (resume(mode=BT.ResumeMode.STEP)).

        With show_progress a background thread prints the state changes as they come.
        """
        nodes = restart_nodes(start_node, recover_from_nodes)
        if tree is None or isinstance(tree, Operation):
            operation = self.operation if tree is None else tree
            self._operation = operation
            if nodes:
                keep = True if keep_blackboard is None else keep_blackboard
                operation.restart_from(*nodes, keep_blackboard=keep, step_wise=step_wise)
            else:
                operation.rerun(
                    wait=False, keep_blackboard=bool(keep_blackboard), step_wise=step_wise
                )
            if show_progress:
                operation.print_progress_in_background()
            return operation
        if nodes or keep_blackboard is not None:
            raise InvalidRequest.before_sending(
                "start_node, recover_from_nodes and keep_blackboard run an operation again: "
                "pass the operation (or None for the latest), e.g. "
                "executive.run(operation, start_node='grip')",
                "run",
            )
        if isinstance(tree, bt_pb2.BehaviorTree):
            message = tree
            check_request(message, "run")  # as proto() does: InvalidRequest, not DecodeError
        else:
            message = as_tree(tree, "run").proto()
        message = named(message)  # `btexec ops` names it: its root, or the call site
        mode = (
            executive_pb2.EXECUTION_MODE_STEP_WISE
            if step_wise
            else executive_pb2.EXECUTION_MODE_UNSPECIFIED
        )
        # Created and started in one call (start): an executive older than that field
        # ignores it and answers ACCEPTED, and is then asked to start it as before.
        created = self._connection.call(
            "CreateOperation",
            self._connection.executive.CreateOperation,
            executive_pb2.CreateOperationRequest(
                behavior_tree=message, start=True, execution_mode=mode
            ),
        )
        operation = Operation(self._connection, created)
        self._operation = operation
        if operation.state == OperationState.ACCEPTED:
            operation.proto = self._connection.call(
                "StartOperation",
                self._connection.executive.StartOperation,
                executive_pb2.StartOperationRequest(name=operation.name, execution_mode=mode),
            )
        if show_progress:
            operation.print_progress_in_background()
        return operation

    def register_tree(
        self, tree: object, **options: Unpack[RegisterOptions]
    ) -> tr_pb2.RegisteredTree:
        """Register a tree for Tasks to call by id like a skill (docs/trees.md), e.g.
        ``register_tree(pick, tree_id="pick", parameters={"object": "string"},
        results={"pose": "btexec.v1.Pose"}, return_value="{'pose': estimate.pose}")``
        (the keywords: TreeRegistry.register). ``solution.register_tree`` does this and
        reloads the skills catalog."""
        return self.trees.register(tree, **options)

    def list_trees(self) -> list[tr_pb2.RegisteredTree]:
        return self.trees.list()

    def get_tree(self, tree_id: str) -> tr_pb2.RegisteredTree:
        return self.trees.get(tree_id)

    def delete_tree(self, tree_id: str) -> None:
        self.trees.delete(tree_id)

    @property
    def operation(self) -> Operation:
        """The latest operation this executive object started."""
        if self._operation is None:
            raise NoOperation("no operation yet: run a tree first (executive.run(...))")
        return self._operation

    def get_operation(self, name: str) -> Operation:
        return Operation(self._connection, self._get(name))

    def operations(self, states: list[OperationState] | None = None) -> list[Operation]:
        """The executive's operations (first page), optionally only in some states."""
        response = self._connection.call(
            "ListOperations",
            self._connection.executive.ListOperations,
            executive_pb2.ListOperationsRequest(
                states=[executive_pb2.OperationState.ValueType(state) for state in states or []]
            ),
        )
        return [Operation(self._connection, proto) for proto in response.operations]

    def _get(self, name: str) -> operations_pb2.Operation:
        return self._connection.call(
            "GetOperation",
            self._connection.executive.GetOperation,
            executive_pb2.GetOperationRequest(name=name),
        )

    def cancel(self, *, wait: bool = True, timeout: float | None = None) -> Operation:
        return self.operation.cancel(wait=wait, timeout=timeout)

    def suspend(self) -> Operation:
        return self.operation.suspend()

    def resume(self) -> Operation:
        return self.operation.resume()

    def await_value(self, value: ValueRef, *, timeout: float | None = None) -> None:
        """Return once the value's key is on the latest operation's blackboard."""
        self.operation.await_value(value, timeout=timeout)

    def is_available(self, value: ValueRef) -> bool:
        """Whether the value's key is on the latest operation's blackboard."""
        return self.operation.is_available(value)

    def get_value(self, value: ValueRef) -> Any:
        """A whole value as its message (wrappers, e.g. counters, as plain values); a field
        path (``result.pose.z``) as Python data."""
        return self.operation.get_value(value)

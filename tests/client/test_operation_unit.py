"""Reading operations without a server: failure messages, progress lines, values, enums."""

from __future__ import annotations

from collections.abc import Iterator

import grpc
import pytest
from btexec.client import (
    ExecutionCanceled,
    ExecutionFailed,
    FailureReason,
    NodeState,
    OperationState,
)
from btexec.client.connection import Connection
from btexec.client.descriptors import ProtoRegistry
from btexec.client.operation import Operation
from btexec.client.progress import event_line
from btexec.client.values import python_value
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import executive_pb2
from google.longrunning import operations_pb2
from google.protobuf import any_pb2, struct_pb2
from google.rpc import status_pb2


@pytest.fixture
def connection() -> Iterator[Connection]:
    channel = grpc.insecure_channel("127.0.0.1:9")  # never called in these tests
    yield Connection.on(channel, ProtoRegistry())
    channel.close()


def _operation(
    connection: Connection, state: int, tree: bt_pb2.BehaviorTree, error: status_pb2.Status | None
) -> Operation:
    metadata = any_pb2.Any()
    metadata.Pack(executive_pb2.RunMetadata(behavior_tree=tree, state=state))  # type: ignore[arg-type]
    proto = operations_pb2.Operation(name="operations/abc", done=True, metadata=metadata)
    if error is not None:
        proto.error.CopyFrom(error)
    return Operation(connection, proto)


def _failed_tree() -> bt_pb2.BehaviorTree:
    tree = bt_pb2.BehaviorTree(name="t", tree_id="root")
    tree.root.id = 1
    tree.root.failure_reason = bt_pb2.FAILURE_REASON_CHILD_FAILED
    child = tree.root.sequence.children.add(id=2, name="boom")
    child.fail.failure_message = "it broke"
    child.failure_reason = bt_pb2.FAILURE_REASON_FAIL_NODE
    return tree


def test_failure_names_the_node_and_its_own_reason(connection: Connection) -> None:
    failure = executive_pb2.NodeFailure(
        tree_id="root",
        node_id=2,
        node_name="boom",
        failure_reason=bt_pb2.FAILURE_REASON_CHILD_FAILED,
        failure_message="it broke",
    )
    detail = any_pb2.Any()
    detail.Pack(failure)
    error = status_pb2.Status(code=2, message="failed", details=[detail])
    operation = _operation(connection, executive_pb2.OPERATION_STATE_FAILED, _failed_tree(), error)
    with pytest.raises(ExecutionFailed) as raised:
        operation._outcome()
    assert str(raised.value) == (
        "operation operations/abc failed at node 'boom' (id 2, tree root): FAIL_NODE: it broke"
    )
    assert raised.value.failure == failure and raised.value.operation is operation
    assert [node.name for node in operation.find_nodes("boom")] == ["boom"]


def test_failure_without_detail_uses_the_status_message(connection: Connection) -> None:
    error = status_pb2.Status(code=2, message="executive restarted")
    operation = _operation(connection, executive_pb2.OPERATION_STATE_FAILED, _failed_tree(), error)
    with pytest.raises(ExecutionFailed, match=r"operations/abc failed: executive restarted"):
        operation._outcome()


def test_canceled_and_succeeded(connection: Connection) -> None:
    canceled = _operation(connection, executive_pb2.OPERATION_STATE_CANCELED, _failed_tree(), None)
    with pytest.raises(ExecutionCanceled, match=r"operations/abc was canceled"):
        canceled._outcome()
    done = _operation(connection, executive_pb2.OPERATION_STATE_SUCCEEDED, _failed_tree(), None)
    assert done._outcome() is done and done.state is OperationState.SUCCEEDED and done.done


def test_nodes_include_subtrees_and_condition_trees(connection: Connection) -> None:
    tree = bt_pb2.BehaviorTree(tree_id="root")
    tree.root.id = 1
    sub = tree.root.sequence.children.add(id=2).sub_tree.tree
    sub.tree_id = "sub"
    sub.root.id = 1
    sub.root.name = "inside"
    gated = tree.root.sequence.children.add(id=3)
    gated.fail.SetInParent()
    cond_tree = getattr(gated.decorators.condition, "not").behavior_tree
    cond_tree.tree_id = "cond"
    cond_tree.root.id = 1
    operation = _operation(connection, executive_pb2.OPERATION_STATE_SUCCEEDED, tree, None)
    assert [(tree_id, node.id) for tree_id, node in operation.nodes()] == [
        ("root", 1),
        ("root", 2),
        ("sub", 1),
        ("root", 3),
        ("cond", 1),
    ]


def test_progress_lines() -> None:
    event = executive_pb2.NodeStateEvent(
        sequence=7,
        tree_id="root",
        node_id=3,
        node_name="echo",
        old_state=bt_pb2.NODE_STATE_RUNNING,
        new_state=bt_pb2.NODE_STATE_SUCCEEDED,
    )
    # The CLI's format (btexec events/run/debug): sequence, time (none here), node, move, why.
    assert event_line(event, "root") == "    7 --:--:--.--- node #3 'echo' RUNNING -> SUCCEEDED"
    event.tree_id = "sub"
    assert event_line(event, "root").endswith("node sub#3 'echo' RUNNING -> SUCCEEDED")
    event.node_name = ""
    event.new_state = bt_pb2.NODE_STATE_FAILED
    event.failure_reason = bt_pb2.FAILURE_REASON_SKILL_ERROR
    event.failure_message = "code 3: no"
    assert event_line(event, "sub", kind="task").endswith(
        "node #3 (task) RUNNING -> FAILED (SKILL_ERROR: code 3: no)"
    )
    event.new_state, event.failure_reason = bt_pb2.NODE_STATE_WAITING, 0
    event.failure_message = "waiting for arm 'panda'"
    assert event_line(event, "sub").endswith("RUNNING -> WAITING (waiting for arm 'panda')")
    operation_event = executive_pb2.NodeStateEvent(
        sequence=9, operation="operations/x", operation_state=executive_pb2.OPERATION_STATE_FAILED
    )
    assert event_line(operation_event) == "    9 --:--:--.--- operation FAILED"


def test_values_from_evaluate() -> None:
    value = struct_pb2.Value()
    value.struct_value.update({"pose": {"z": 1.0}, "tags": ["a", True, None]})
    assert python_value(value) == {"pose": {"z": 1.0}, "tags": ["a", True, None]}
    assert python_value(struct_pb2.Value(number_value=3.0), "int") == 3
    assert isinstance(python_value(struct_pb2.Value(number_value=3.0), "int"), int)
    assert isinstance(python_value(struct_pb2.Value(number_value=3.0), "double"), float)
    assert python_value(struct_pb2.Value(string_value="12345678901234567890"), "uint") == (
        12345678901234567890
    )
    assert python_value(struct_pb2.Value(string_value="aGk="), "bytes") == b"hi"
    assert python_value(struct_pb2.Value(string_value="aGk="), "string") == "aGk="
    assert python_value(struct_pb2.Value()) is None


def test_enums_mirror_the_protos() -> None:
    for enum_type, wrapper, prefix in (
        (OperationState, executive_pb2.OperationState, "OPERATION_STATE_"),
        (NodeState, bt_pb2.NodeState, "NODE_STATE_"),
        (FailureReason, bt_pb2.FailureReason, "FAILURE_REASON_"),
    ):
        expected = {name.removeprefix(prefix): number for name, number in wrapper.items()}
        assert {member.name: member.value for member in enum_type} == expected
    assert str(NodeState.RUNNING) == "RUNNING"

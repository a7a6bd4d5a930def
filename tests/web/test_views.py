"""The JSON the pages read: short state names, epoch-ms times, the whole failure message, every
node with its parent, blackboard writes told apart from state changes."""

from __future__ import annotations

from btexec.server.web import views
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2
from google.longrunning import operations_pb2
from google.protobuf import any_pb2, wrappers_pb2
from google.rpc import status_pb2

LONG = "gripper jammed " * 40


def _operation() -> operations_pb2.Operation:
    tree = bt.BehaviorTree(name="t", tree_id="root")
    tree.root.id = 1
    tree.root.name = "main"
    first = tree.root.sequence.children.add(id=2, name="grip")
    first.task.call_behavior.skill_id = "grasp"
    first.task.call_behavior.return_value_name = "g"
    first.state = bt.NODE_STATE_FAILED
    first.failure_message = LONG
    tree.root.sequence.children.add(id=3, name="after").task.call_behavior.skill_id = "noop"
    metadata = executive_pb2.RunMetadata(
        behavior_tree=tree, state=executive_pb2.OPERATION_STATE_FAILED, execution=1
    )
    metadata.start_time.FromMilliseconds(1000)
    metadata.end_time.FromMilliseconds(3500)
    failure = any_pb2.Any()
    failure.Pack(
        executive_pb2.NodeFailure(
            tree_id="root",
            node_id=2,
            node_name="grip",
            failure_reason=bt.FAILURE_REASON_SKILL_ERROR,
            failure_message=LONG,
        )
    )
    operation = operations_pb2.Operation(name="operations/abc", done=True)
    operation.metadata.Pack(metadata)
    operation.error.CopyFrom(status_pb2.Status(code=2, message="grip failed", details=[failure]))
    return operation


def test_summary_names_the_failed_node_and_keeps_its_whole_message() -> None:
    summary = views.operation_summary(_operation())
    assert summary["id"] == "abc" and summary["state"] == "FAILED"
    assert summary["start_time"] == 1000.0 and summary["duration_ms"] == 2500.0
    assert summary["failure"]["node"] == "grip"
    assert summary["failure"]["reason"] == "SKILL_ERROR"
    assert summary["failure"]["node_message"] == LONG


def test_nodes_come_parents_first_with_their_parent_index() -> None:
    nodes = views.operation_detail(_operation())["nodes"]
    assert [(n["node_id"], n["parent"]) for n in nodes] == [(1, -1), (2, 0), (3, 0)]
    grip = nodes[1]
    assert grip["skill"] == "grasp" and grip["result_key"] == "g"
    assert grip["state"] == "FAILED" and grip["failure_message"] == LONG


def test_a_blackboard_write_is_not_a_state_change() -> None:
    event = executive_pb2.NodeStateEvent(sequence=7, tree_id="root", node_id=2)
    event.blackboard.key = "count"
    event.blackboard.value.Pack(wrappers_pb2.Int64Value(value=3))
    item = views.event_json(event)
    assert item["blackboard"] == {
        "key": "count",
        "type": "google.protobuf.Int64Value",
        "value": {"@type": "type.googleapis.com/google.protobuf.Int64Value", "value": "3"},
        "deleted": False,
    }
    assert item["operation_state"] == "" and item["new_state"] == "UNSPECIFIED"
    state = views.event_json(
        executive_pb2.NodeStateEvent(sequence=8, new_state=bt.NODE_STATE_RUNNING)
    )
    assert "blackboard" not in state and state["new_state"] == "RUNNING"

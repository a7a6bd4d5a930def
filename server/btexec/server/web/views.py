"""Protobuf messages as the JSON the page reads: short enum names, times in epoch ms.

One place decides how an operation, an event, a node or a blackboard value looks in the
browser, so the operations list, the operation page and its live stream agree.
"""

from __future__ import annotations

import base64
from typing import Any

from btexec.client.cli import _model
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2
from btexec.v1.enums import short_name
from google.longrunning import operations_pb2
from google.protobuf import any_pb2, descriptor_pool, json_format, timestamp_pb2
from google.protobuf.message import Message
from google.rpc import status_pb2

Json = dict[str, Any]


def node_state(value: int) -> str:
    return short_name(bt.NodeState, value)


def operation_state(value: int) -> str:
    return short_name(executive_pb2.OperationState, value)


def failure_reason(value: int) -> str:
    return "" if value == 0 else short_name(bt.FailureReason, value)


def millis(stamp: timestamp_pb2.Timestamp) -> float | None:
    """Epoch milliseconds, None for an unset time (JavaScript's Date takes it as is)."""
    if stamp.seconds == 0 and stamp.nanos == 0:
        return None
    return stamp.seconds * 1000.0 + stamp.nanos / 1e6


def any_json(value: any_pb2.Any, pool: descriptor_pool.DescriptorPool | None) -> Any:
    """An Any as protobuf JSON; one the pool cannot name as its type and base64 bytes."""
    if not value.type_url:
        return None
    try:
        return json_format.MessageToDict(value, descriptor_pool=pool)
    except (TypeError, KeyError, json_format.Error):
        try:
            return json_format.MessageToDict(value)
        except (TypeError, KeyError, json_format.Error):
            return {"@type": value.type_url, "bytes": base64.b64encode(value.value).decode()}


def message_json(message: Message) -> Json:
    return json_format.MessageToDict(message, preserving_proto_field_name=True)


def metadata_of(operation: operations_pb2.Operation) -> executive_pb2.RunMetadata:
    metadata = executive_pb2.RunMetadata()
    operation.metadata.Unpack(metadata)
    return metadata


def failure_of(operation: operations_pb2.Operation) -> Json | None:
    """The failed node and the whole message (never cut short), or None."""
    if not operation.HasField("error"):
        return None
    status: status_pb2.Status = operation.error
    summary: Json = {"message": status.message, "node": "", "reason": "", "node_message": ""}
    for detail in status.details:
        failure = executive_pb2.NodeFailure()
        if detail.Unpack(failure):
            summary.update(
                node=failure.node_name or f"{failure.tree_id}/{failure.node_id}",
                tree_id=failure.tree_id,
                node_id=failure.node_id,
                reason=failure_reason(failure.failure_reason),
                node_message=failure.failure_message,
            )
    return summary


def operation_summary(operation: operations_pb2.Operation) -> Json:
    """One row of the operations page."""
    metadata = metadata_of(operation)
    start, end = millis(metadata.start_time), millis(metadata.end_time)
    fields = executive_pb2.RunMetadata.DESCRIPTOR.fields_by_name
    creator = getattr(metadata, "creator", "") if "creator" in fields else ""
    return {
        "name": operation.name,
        "id": operation.name.removeprefix("operations/"),
        "state": operation_state(metadata.state),
        "done": operation.done,
        "tree_name": metadata.behavior_tree.name or metadata.behavior_tree.root.name,
        "tree_id": metadata.behavior_tree.tree_id,
        "create_time": millis(metadata.create_time),
        "start_time": start,
        "end_time": end,
        "duration_ms": (end - start) if start is not None and end is not None else None,
        "execution": metadata.execution,
        "last_sequence": metadata.last_sequence,
        "creator": creator,
        "failure": failure_of(operation),
    }


def _node_json(
    view: _model.NodeView,
    parent: int,
    label: str,
    condition: bool,
    pool: descriptor_pool.DescriptorPool | None,
) -> Json:
    node = view.node
    item: Json = {
        "tree_id": view.tree_id,
        "node_id": node.id,
        "name": view.title,
        "kind": view.kind,
        "detail": view.detail,
        "guard": view.guard,
        "parent": parent,
        "label": label,
        "condition": condition,
        "tree_name": view.tree_name,
        "state": node_state(node.state),
        "failure_reason": failure_reason(node.failure_reason),
        "failure_message": node.failure_message,
    }
    if node.WhichOneof("kind") == "task":
        call = node.task.call_behavior
        item["skill"] = call.skill_id
        item["parameters"] = any_json(call.parameters, pool)
        item["assignments"] = [
            {"path": a.parameter_path, "cel": a.cel_expression} for a in call.assignments
        ]
        item["result_key"] = call.return_value_name
        if call.HasField("timeout"):
            item["timeout_s"] = call.timeout.ToTimedelta().total_seconds()
    return item


def tree_nodes(
    tree: bt.BehaviorTree, pool: descriptor_pool.DescriptorPool | None = None
) -> list[Json]:
    """Every node, parents before children, each naming its parent's index (-1 for the root)."""
    nodes: list[Json] = []
    stack: list[tuple[_model.NodeView, int, str, bool]] = [(_model.build(tree), -1, "", False)]
    while stack:
        view, parent, label, condition = stack.pop()
        index = len(nodes)
        nodes.append(_node_json(view, parent, label, condition, pool))
        for edge in reversed(view.edges):
            stack.append((edge.child, index, edge.label, edge.condition))
    return nodes


def operation_detail(
    operation: operations_pb2.Operation, pool: descriptor_pool.DescriptorPool | None = None
) -> Json:
    """The operation page's first view: the summary and every node with its state."""
    detail = operation_summary(operation)
    detail["nodes"] = tree_nodes(metadata_of(operation).behavior_tree, pool)
    return detail


def event_json(
    event: executive_pb2.NodeStateEvent, pool: descriptor_pool.DescriptorPool | None = None
) -> Json:
    """One WatchOperation event; `operation_state` is "" on a node's event."""
    item: Json = {
        "sequence": event.sequence,
        "execution": event.execution,
        "tree_id": event.tree_id,
        "node_id": event.node_id,
        "node_name": event.node_name,
        "old_state": node_state(event.old_state),
        "new_state": node_state(event.new_state),
        "failure_reason": failure_reason(event.failure_reason),
        "failure_message": event.failure_message,
        "time": millis(event.time),
        "operation_state": ""
        if not event.operation_state
        else operation_state(event.operation_state),
    }
    if event.HasField("blackboard"):
        write = event.blackboard
        item["blackboard"] = {
            "key": write.key,
            "type": write.value.type_url.rsplit("/", 1)[-1],
            "value": None if write.deleted else any_json(write.value, pool),
            "deleted": write.deleted,
        }
    return item

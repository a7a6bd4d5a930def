"""One line of text per event (a state change or a blackboard write), for ``show_progress``."""

from __future__ import annotations

from btexec.client.replay import write_text
from btexec.client.states import FailureReason, NodeState, OperationState, name_of
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import executive_pb2


def format_event(
    event: executive_pb2.NodeStateEvent, root_tree_id: str = "", kind: str = ""
) -> str:
    """E.g. ``[   7] echo (node 3): RUNNING -> SUCCEEDED``; subtrees show their tree id,
    unnamed nodes their kind (``sequence``) where known."""
    head = f"[{event.sequence:>4}]"
    if event.HasField("blackboard"):  # a write: the value as JSON, cut short
        by = f" (by {event.node_name or 'node ' + str(event.node_id)})" if event.node_id else ""
        return f"{head} blackboard {write_text(event.blackboard)}{by}"
    if event.operation_state:
        return (
            f"{head} operation {event.operation}: {name_of(OperationState, event.operation_state)}"
        )
    where = f"node {event.node_id}"
    if event.tree_id and event.tree_id != root_tree_id:
        where = f"tree {event.tree_id} node {event.node_id}"
    name = event.node_name or kind or "(unnamed)"
    line = (
        f"{head} {name} ({where}): {name_of(NodeState, event.old_state)} -> "
        f"{name_of(NodeState, event.new_state)}"
    )
    if event.new_state == bt_pb2.NODE_STATE_FAILED:
        reason = name_of(FailureReason, event.failure_reason)
        line += f" [{reason}" + (f": {event.failure_message}]" if event.failure_message else "]")
    return line

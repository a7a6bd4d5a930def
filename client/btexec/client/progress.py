"""One line of text per event (a state change or a blackboard write): the one event-line format.

``show_progress`` in a notebook and the CLI's ``btexec run``, ``btexec events`` and
``btexec debug`` print the same lines, e.g.
``    7 12:00:00.002 node #3 'echo' RUNNING -> SUCCEEDED``: sequence, local time to the
millisecond, the node (``sub#3`` in a called or subtree), its move and, where there is one,
why (a failure's reason and message, or what a WAITING Task waits for).
"""

from __future__ import annotations

from datetime import UTC

from btexec.client.replay import write_text
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import executive_pb2
from btexec.v1.enums import short_name
from google.protobuf import descriptor_pool


def event_time(event: executive_pb2.NodeStateEvent) -> str:
    """The event's time of day, local, to the millisecond."""
    if not event.HasField("time"):
        return "--:--:--.---"
    moment = event.time.ToDatetime(tzinfo=UTC).astimezone()
    return moment.strftime("%H:%M:%S.") + f"{moment.microsecond // 1000:03d}"


def event_line(
    event: executive_pb2.NodeStateEvent,
    root_tree: str = "",
    pool: descriptor_pool.DescriptorPool | None = None,
    kind: str = "",
) -> str:
    """One event as one plain line: sequence, time, node, transition, failure; or a
    blackboard write, its value as JSON (its type from `pool`, the skills' messages). An
    unnamed node shows `kind` (``sequence``) where the caller knows it."""
    head = f"{event.sequence:>5} {event_time(event)}"
    if event.HasField("blackboard"):  # a write, its value cut short
        by = ""
        if event.node_id:
            name = f" {event.node_name!r}" if event.node_name else ""
            by = f" (by{name} #{event.node_id})"
        return f"{head} blackboard {write_text(event.blackboard, pool=pool)}{by}"
    if event.operation_state:
        return f"{head} operation {short_name(executive_pb2.OperationState, event.operation_state)}"
    where = f"#{event.node_id}"
    if event.tree_id and event.tree_id != root_tree:
        where = f"{event.tree_id}#{event.node_id}"
    name = f" {event.node_name!r}" if event.node_name else (f" ({kind})" if kind else "")
    states = bt_pb2.NodeState
    line = (
        f"{head} node {where}{name} "
        f"{short_name(states, event.old_state)} -> {short_name(states, event.new_state)}"
    )
    if event.new_state == bt_pb2.NODE_STATE_WAITING:  # what it waits for, and who holds it
        line += f" ({event.failure_message})"
    elif event.failure_reason or event.failure_message:
        reason = short_name(bt_pb2.FailureReason, event.failure_reason)
        line += f" ({reason}: {event.failure_message})"
    return line

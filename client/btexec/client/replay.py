"""An operation as it stood at one event, rebuilt from its events (for timelines, notebooks).

WatchOperation streams every node and operation state change and every blackboard write
(NodeStateEvent.blackboard) in one numbered sequence, so events 1..N are all it takes to
know the node states and the blackboard at N. The rules (the executive's own replay,
btexec.server.replay, follows the same):

- each execution starts afresh: the first event of a new execution clears the blackboard
  and the node states (a node with no event yet is as the execution started it, ACCEPTED);
- a state event sets its node's state, or the operation's on operation-level events;
- a write sets its key's value; a deletion removes the key.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass, field

from btexec.v1 import executive_pb2
from google.protobuf import any_pb2, descriptor_pool, json_format, message_factory

_NUMBERS = frozenset(
    f"google.protobuf.{kind}Value" for kind in ("Int64", "UInt64", "Int32", "UInt32")
)
NodeKey = tuple[str, int]
"""(tree_id, node_id) of a node."""


@dataclass
class Replay:
    """The operation after event `sequence`: node states (NodeState numbers) by NodeKey,
    the operation's state, and the blackboard (key -> Any)."""

    sequence: int = 0
    execution: int = 0
    operation_state: int = 0
    node_states: dict[NodeKey, int] = field(default_factory=dict)
    values: dict[str, any_pb2.Any] = field(default_factory=dict)

    def apply(self, event: executive_pb2.NodeStateEvent) -> None:
        """One more event (events must come in sequence order)."""
        if event.execution != self.execution:
            self.execution = event.execution
            self.node_states.clear()
            self.values.clear()
        self.sequence = event.sequence
        if event.HasField("blackboard"):
            write = event.blackboard
            if write.deleted:
                self.values.pop(write.key, None)
            else:
                value = any_pb2.Any()
                value.CopyFrom(write.value)
                self.values[write.key] = value
        elif event.operation_state:
            self.operation_state = event.operation_state
        else:
            self.node_states[(event.tree_id, event.node_id)] = event.new_state


def replay(events: Iterable[executive_pb2.NodeStateEvent], sequence: int | None = None) -> Replay:
    """The operation after the events up to `sequence` (all of them when None)."""
    state = Replay()
    for event in events:
        if sequence is not None and event.sequence > sequence:
            break
        state.apply(event)
    return state


def value_text(
    value: any_pb2.Any, limit: int = 80, pool: descriptor_pool.DescriptorPool | None = None
) -> str:
    """A value as compact JSON (protobuf JSON where its type is in `pool`, by default the
    default pool), cut to `limit` characters; an unknown type shows its name and size."""
    name = value.type_url.rsplit("/", 1)[-1]
    try:
        try:
            descriptor = (pool or descriptor_pool.Default()).FindMessageTypeByName(name)
        except KeyError:  # a well-known type the given pool lacks
            descriptor = descriptor_pool.Default().FindMessageTypeByName(name)
        message = message_factory.GetMessageClass(descriptor)()
        if not value.Unpack(message):
            raise TypeError(name)
        plain: object = json_format.MessageToDict(message, preserving_proto_field_name=True)
        if name in _NUMBERS:  # protobuf JSON quotes 64-bit integers: show the number
            plain = getattr(message, "value", 0)
        text = json.dumps(plain, separators=(",", ":"))
    except (KeyError, TypeError, ValueError, json_format.Error):
        text = f"<{name}, {len(value.value)} bytes>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def write_text(
    write: executive_pb2.BlackboardWrite,
    limit: int = 80,
    pool: descriptor_pool.DescriptorPool | None = None,
) -> str:
    """E.g. ``estimate_pose_result = {"pose":{...}}`` or ``fixed deleted``."""
    if write.deleted:
        return f"{write.key} deleted"
    return f"{write.key} = {value_text(write.value, limit, pool)}"

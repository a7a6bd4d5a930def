"""An operation as it stood at one event: node states and blackboard rebuilt from events.

The event seam (events.py) carries every state change and every blackboard write in one
sequence, so events 1..N are enough to know the operation at N. The rules, shared with
the client's replay (btexec.client.replay):

- each execution starts afresh: the first event of a new execution clears the
  blackboard and the node states (the executive clears and resets them without an event);
- a state event sets its node's state (or the operation's, on operation-level events);
- a write sets its key's value; a deletion removes the key.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

from btexec.server.events import INT64_TYPE_URL, EventRecord
from google.protobuf import any_pb2, wrappers_pb2


@dataclass
class Replayed:
    """Node states by (tree_id, node_id), the operation's state, and the blackboard."""

    sequence: int = 0
    execution: int = 0
    operation_state: int = 0
    node_states: dict[tuple[str, int], int] = field(default_factory=dict)
    values: dict[str, any_pb2.Any] = field(default_factory=dict)


def value_of(record: EventRecord) -> any_pb2.Any:
    """A write's value as an Any (a counter's int packs as an Int64Value)."""
    if isinstance(record.value, int):
        packed = any_pb2.Any()
        packed.Pack(wrappers_pb2.Int64Value(value=record.value))
        return packed
    assert record.value is not None, "a deletion has no value"
    return any_pb2.Any(type_url=record.type_url or INT64_TYPE_URL, value=record.value)


def apply(state: Replayed, record: EventRecord) -> None:
    """One more event."""
    if record.execution != state.execution:
        state.execution = record.execution
        state.node_states.clear()
        state.values.clear()
    state.sequence = record.sequence
    if record.key:
        if record.value is None:
            state.values.pop(record.key, None)
        else:
            state.values[record.key] = value_of(record)
    elif record.operation_state:
        state.operation_state = record.operation_state
    else:
        state.node_states[(record.tree_id, record.node_id)] = record.new_state


def replay(events: Iterable[EventRecord], sequence: int | None = None) -> Replayed:
    """The operation after the events up to `sequence` (all of them when None)."""
    state = Replayed()
    for record in events:
        if sequence is not None and record.sequence > sequence:
            break
        apply(state, record)
    return state

"""What every btexec package says about the API's enums, defined once: short names and ends.

The executive, its CLI and web view, the client and the tests all print enum values without
their prefix ("RUNNING", not "NODE_STATE_RUNNING") and all ask whether a state is an end.
Each used to spell that out itself (four sets of terminal states, five prefix strippers);
here is the one place, in the API package every other package already depends on.
"""

from __future__ import annotations

import re
from typing import Protocol

from btexec.v1 import behavior_tree_pb2, executive_pb2
from google.protobuf.descriptor import EnumDescriptor

OPERATION_ENDS: frozenset[executive_pb2.OperationState.ValueType] = frozenset(
    {
        executive_pb2.OPERATION_STATE_SUCCEEDED,
        executive_pb2.OPERATION_STATE_FAILED,
        executive_pb2.OPERATION_STATE_CANCELED,
    }
)
"""The operation states a run ends in: the last event of an execution's stream."""

NODE_ENDS: frozenset[behavior_tree_pb2.NodeState.ValueType] = frozenset(
    {
        behavior_tree_pb2.NODE_STATE_SUCCEEDED,
        behavior_tree_pb2.NODE_STATE_FAILED,
        behavior_tree_pb2.NODE_STATE_CANCELED,
    }
)
"""The node states a node's run ends in (a Loop or Retry may select it again)."""


class Enum(Protocol):
    """A generated proto enum (``behavior_tree_pb2.NodeState``): its descriptor is all we read."""

    @property
    def DESCRIPTOR(self) -> EnumDescriptor: ...


_WORD = re.compile(r"(?<!^)(?=[A-Z])")
_KNOWN: dict[str, frozenset[int]] = {}


def known(enum: Enum) -> frozenset[int]:
    """The numbers ``enum`` defines, for checking a request's value: built once per enum.
    The generated ``values()`` walks the descriptor and builds a list at every call, and
    StartOperation asked it on every start."""
    name = enum.DESCRIPTOR.full_name
    numbers = _KNOWN.get(name)
    if numbers is None:
        numbers = _KNOWN[name] = frozenset(v.number for v in enum.DESCRIPTOR.values)
    return numbers


def prefix(enum: Enum) -> str:
    """The prefix every value of ``enum`` carries, from its type name (buf's
    ENUM_VALUE_PREFIX rule): NodeState -> "NODE_STATE_"."""
    return _WORD.sub("_", enum.DESCRIPTOR.name).upper() + "_"


def short_name(enum: Enum, value: int) -> str:
    """``value``'s name without the enum's prefix ("RUNNING"), or the number itself for a
    value this build does not know (a newer peer's), so printing never raises."""
    described = enum.DESCRIPTOR.values_by_number.get(value)
    if described is None:
        return str(value)
    return str(described.name).removeprefix(prefix(enum))

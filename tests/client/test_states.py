"""btexec.client.states spells out each proto enum's values so that mypy and editors know
`OperationState.SUCCEEDED`; this checks each list is exactly its proto enum (names without the
prefix, the proto's numbers), so a value added to the .proto cannot be missed here.
"""

from __future__ import annotations

import enum

import pytest
from btexec.client.states import FailureReason, NodeState, OperationState, name_of
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from btexec.v1.enums import Enum, short_name

MIRRORS: list[tuple[type[enum.IntEnum], Enum]] = [
    (OperationState, ex.OperationState),
    (NodeState, bt.NodeState),
    (FailureReason, bt.FailureReason),
]


@pytest.mark.parametrize(("mirror", "proto"), MIRRORS, ids=lambda m: getattr(m, "__name__", ""))
def test_each_client_enum_is_its_proto_enum(mirror: type[enum.IntEnum], proto: Enum) -> None:
    expected = {short_name(proto, value.number): value.number for value in proto.DESCRIPTOR.values}
    assert {member.name: member.value for member in mirror} == expected


def test_str_is_the_bare_name_and_unknown_numbers_print() -> None:
    assert str(OperationState.SUCCEEDED) == "SUCCEEDED"
    assert str(NodeState(bt.NODE_STATE_WAITING)) == "WAITING"
    assert name_of(FailureReason, bt.FAILURE_REASON_TIMEOUT) == "TIMEOUT"
    assert name_of(NodeState, 999) == "999"

"""btexec.v1.enums: one definition of the short names and the end states, for every package.

The short name is derived from the enum's type name (buf's ENUM_VALUE_PREFIX rule), so a new
enum in any .proto gets it for free; this checks the rule holds for every enum there is.
"""

from __future__ import annotations

import importlib

from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from btexec.v1.enums import NODE_ENDS, OPERATION_ENDS, prefix, short_name
from google.protobuf.descriptor import EnumDescriptor
from google.protobuf.internal.enum_type_wrapper import EnumTypeWrapper

MODULES = ["audit", "behavior_tree", "blackboard", "diagnostics", "executive", "skill"]
MODULES += ["tree_registry", "world"]


def every_enum() -> list[EnumDescriptor]:
    found: list[EnumDescriptor] = []
    for name in MODULES:
        file = importlib.import_module(f"btexec.v1.{name}_pb2").DESCRIPTOR
        found += file.enum_types_by_name.values()
        stack = list(file.message_types_by_name.values())
        while stack:
            message = stack.pop()
            found += message.enum_types
            stack += message.nested_types
    return found


def test_every_value_of_every_api_enum_carries_the_derived_prefix() -> None:
    enums = every_enum()
    assert len(enums) >= 10
    for descriptor in enums:
        wrapper = EnumTypeWrapper(descriptor)
        for value in descriptor.values:
            assert value.name.startswith(prefix(wrapper)), (descriptor.full_name, value.name)
            assert short_name(wrapper, value.number) == value.name[len(prefix(wrapper)) :]


def test_short_names_and_unknown_numbers() -> None:
    assert short_name(bt.NodeState, bt.NODE_STATE_WAITING) == "WAITING"
    assert short_name(ex.OperationState, ex.OPERATION_STATE_SUSPENDING) == "SUSPENDING"
    assert short_name(bt.FailureReason, bt.FAILURE_REASON_RESOURCE_CONFLICT) == "RESOURCE_CONFLICT"
    assert short_name(ex.ResumeMode, ex.RESUME_MODE_STEP) == "STEP"
    assert short_name(bt.NodeState, 999) == "999"  # a newer peer's value prints, never raises


def test_the_end_states() -> None:
    assert {short_name(ex.OperationState, s) for s in OPERATION_ENDS} == {
        "SUCCEEDED",
        "FAILED",
        "CANCELED",
    }
    assert {short_name(bt.NodeState, s) for s in NODE_ENDS} == {"SUCCEEDED", "FAILED", "CANCELED"}

"""The client's side of issue 13: on_failure, BT.ExtendedStatusMatch, for-each Loops and
declared skill errors, checked on the protos they build (no server)."""

from __future__ import annotations

import pytest
from btexec.client import BT
from btexec.client.skills import SkillInfo, _doc
from btexec.skills import ErrorCode, skill
from btexec.skills.descriptors import describe
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from google.protobuf import empty_pb2, wrappers_pb2


def test_emit_extended_status_to_and_wrapping() -> None:
    node = BT.Fail("x").on_failure.emit_extended_status_to("task_error")
    assert node.proto().decorators.on_failure.emit_extended_status.to_blackboard_key == (
        "task_error"
    )
    wrapped = BT.Sequence([BT.Fail("x")]).on_failure.emit_extended_status(
        "cell.pick", 7, title="pick failed", to_blackboard_key="pick_error"
    )
    emit = wrapped.proto().decorators.on_failure.emit_extended_status
    assert emit.to_blackboard_key == "pick_error"
    assert (emit.extended_status.component, emit.extended_status.code) == ("cell.pick", 7)
    assert emit.extended_status.title == "pick failed"


def test_on_failure_status_reference_and_bad_keys() -> None:
    node = BT.Fail("x")
    with pytest.raises(ValueError, match="emits no status"):
        _ = node.on_failure.status
    node.on_failure.emit_extended_status_to("task_error")
    assert str(node.on_failure.status.code) == "task_error.code"
    with pytest.raises(ValueError, match="not usable in CEL"):
        node.on_failure.emit_extended_status_to("task-error")
    with pytest.raises(ValueError, match="needs a component"):
        node.on_failure.emit_extended_status("", 3, to_blackboard_key="k")


def test_extended_status_match() -> None:
    condition = BT.ExtendedStatusMatch("task_error", component="grasp", code=2101)
    assert condition.proto() == bt_pb2.Condition(
        status_match=bt_pb2.ExtendedStatusMatch(
            blackboard_key="task_error", component="grasp", code=2101
        )
    )
    with pytest.raises(ValueError, match="int64"):
        BT.ExtendedStatusMatch("task_error", code=2**63)


def test_for_each_loop_proto() -> None:
    loop = BT.Loop(
        do_child=BT.Fail("x"),
        for_each_generator_cel_expression="[a, b]",
        for_each_value_key="item",
    )
    spec = loop.proto().loop.for_each
    assert (spec.generator_cel_expression, spec.value_blackboard_key) == ("[a, b]", "item")
    assert str(loop.for_each_value) == "item"
    protos = BT.Loop(
        do_child=BT.Fail("x"),
        for_each_protos=[wrappers_pb2.Int64Value(value=3)],
        for_each_value_key="item",
    )
    assert len(protos.proto().loop.for_each.protos.items) == 1


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"max_times": 2}, "max_times cannot be combined with for_each"),
        ({"while_condition": "true"}, "while_condition cannot be combined"),
        ({"for_each_value_key": None}, "needs for_each_value_key"),
        ({"for_each_protos": [wrappers_pb2.Int64Value()]}, "not both"),
    ],
)
def test_bad_for_each_is_refused_in_the_client(kwargs: dict[str, object], message: str) -> None:
    arguments: dict[str, object] = {
        "do_child": BT.Fail("x"),
        "for_each_generator_cel_expression": "[1]",
        "for_each_value_key": "item",
        **kwargs,
    }
    with pytest.raises(ValueError, match=message):
        BT.Loop(**arguments)  # type: ignore[arg-type]


def test_declared_errors_are_published_and_shown_in_help() -> None:
    jammed = ErrorCode(2101, "GRIPPER_JAMMED", "open and re-home")

    @skill(errors=[jammed, (2202, "OBJECT_NOT_FOUND")])
    async def grip(params: empty_pb2.Empty, context: object) -> None:
        raise jammed("stuck")

    published = describe(grip)
    assert [(e.code, e.name) for e in published.error_codes] == [
        (2101, "GRIPPER_JAMMED"),
        (2202, "OBJECT_NOT_FOUND"),
    ]
    info = SkillInfo(
        "grip",
        "",
        empty_pb2.Empty,
        None,
        empty_pb2.Empty(),
        "",
        ((2101, "GRIPPER_JAMMED", "open and re-home"),),
    )
    assert "2101 GRIPPER_JAMMED: open and re-home" in _doc(info)
    with pytest.raises(ValueError, match="declared twice"):
        skill(errors=[jammed, jammed])(grip.function)
    with pytest.raises(ValueError, match="non-zero"):
        ErrorCode(0, "NONE")

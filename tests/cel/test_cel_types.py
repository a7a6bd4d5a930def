"""btexec's CEL additions over celpy: message types in expressions (literals, type values, enum
constants and conversions), backtick-quoted field names, two-variable comprehensions, and
their costs. Real blackboard message types (btexec.v1's world messages) throughout."""

from __future__ import annotations

import re
from typing import Any

import pytest
from btexec.server.blackboard import Blackboard
from btexec.server.cel import (
    CelCompileError,
    CelCostError,
    CelCostEstimateError,
    CelEvaluationError,
    compile_expression,
)
from btexec.server.cel_values import MessageValue, message_type_value
from btexec.v1 import behavior_tree_pb2, world_pb2
from celpy import celtypes as ct

from tests.cel.test_cost import ints, literal


def no_resolver(packed: Any) -> Any:
    raise KeyError(packed.type_url)


def board() -> Blackboard:
    bb = Blackboard(no_resolver)
    bb.set_message("pose", world_pb2.Pose(x=0.25, y=1.0, z=0.5))
    bb.set_message("cube", world_pb2.WorldObject(name="red_cube", held=True))
    return bb


def run(text: str, variables: Any = None) -> Any:
    return compile_expression(text).evaluate(board() if variables is None else variables)


# ------------------------------------------------------------------ message literals


def test_a_message_literal_builds_the_message() -> None:
    value = run("btexec.v1.Pose{x: 1.0, y: 2.0}")
    assert isinstance(value, MessageValue) and value.type_name == "btexec.v1.Pose"
    assert run("btexec.v1.Pose{x: 1.0, y: 2.0}.y == 2.0") is not None
    assert bool(run("btexec.v1.Pose{x: 1.0, y: 2.0}.y == 2.0"))
    assert bool(run("btexec.v1.Pose{x: 1.0, y: 2.0}.z == 0.0"))  # an absent field: its default


def test_a_literal_equals_the_blackboard_message_with_the_same_fields() -> None:
    assert bool(run("pose == btexec.v1.Pose{x: 0.25, y: 1.0, z: 0.5}"))
    assert not bool(run("pose == btexec.v1.Pose{x: 0.25}"))


def test_presence_follows_protobuf() -> None:
    assert bool(run("has(btexec.v1.WorldObject{pose: btexec.v1.Pose{}}.pose)"))
    assert not bool(run("has(btexec.v1.WorldObject{}.pose)"))
    assert not bool(run("has(btexec.v1.WorldObject{held: false}.held)"))  # proto3 default


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("btexec.v1.Pose{x: 1}", "field btexec.v1.Pose.x is double, not int"),
        ("btexec.v1.Pose{w: 1.0}", "no such field 'w' on btexec.v1.Pose"),
        ("btexec.v1.WorldObject{pose: {'x': 1.0}}", "is btexec.v1.Pose, not map"),
        ("btexec.v1.WorldObject{name: 1/0}", "division by zero"),
        ("int{value: 1}", "int is not a message type"),
        ("cube{}", "btexec.v1.WorldObject is not a message type"),
    ],
)
def test_a_literal_that_does_not_fit_is_an_evaluation_error(text: str, message: str) -> None:
    with pytest.raises(CelEvaluationError, match=message):
        run(text)


def test_well_known_type_literals_are_their_cel_values() -> None:
    assert run("google.protobuf.Int64Value{value: 7}") == 7
    assert run("google.protobuf.FloatValue{value: 1.5}") == 1.5
    assert list(run("google.protobuf.ListValue{values: [1.0, 'a']}")) == [1.0, "a"]


def test_an_unknown_type_is_an_unknown_name() -> None:
    with pytest.raises(CelEvaluationError, match="unknown blackboard key 'nosuch'"):
        run("nosuch.Type{a: 1}")


# ------------------------------------------------------------------ types and enums


def test_type_of_a_message_is_its_message_type() -> None:
    assert bool(run("type(pose) == btexec.v1.Pose"))
    assert not bool(run("type(pose) == btexec.v1.WorldObject"))
    assert run("type(cube)") is message_type_value(world_pb2.WorldObject.DESCRIPTOR)
    assert run("type(1)") is ct.IntType and run("int") is ct.IntType


def test_enum_constants_are_ints() -> None:
    running = behavior_tree_pb2.NODE_STATE_RUNNING
    assert run("btexec.v1.NodeState.NODE_STATE_RUNNING") == running
    assert run("btexec.v1.NodeState('NODE_STATE_RUNNING')") == running
    assert run("btexec.v1.NodeState(4)") == 4
    with pytest.raises(CelEvaluationError, match="no value named 'NOPE'"):
        run("btexec.v1.NodeState('NOPE')")
    with pytest.raises(CelEvaluationError, match="out of range"):
        run("btexec.v1.NodeState(5000000000)")


def test_a_function_named_like_no_enum_is_still_a_compile_error() -> None:
    with pytest.raises(CelCompileError, match="unknown function 'NodeStat'"):
        compile_expression("btexec.v1.NodeStat(1)")


# ------------------------------------------------------------------ quoted field names


def test_backticks_quote_field_names() -> None:
    assert run("{'content-type': 'json'}.`content-type` == 'json'", {})
    assert bool(run("has({'a.b': 1}.`a.b`)", {}))
    assert bool(run("'`x`' == '`' + 'x' + '`'", {}))  # inside strings they are just backticks
    assert run("// it's `x`\n{'a-b': 1}.`a-b` // `y`", {}) == 1  # and inside comments


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("`x` == 1", "only a field name (after '.' or in a message literal) may be quoted"),
        ("m.`a", "a quoted name is"),
        ("m.`a+b`", "a quoted name is"),
    ],
)
def test_a_misplaced_or_bad_quoted_name_is_a_compile_error(text: str, message: str) -> None:
    with pytest.raises(CelCompileError, match=re.escape(message)):
        compile_expression(text)


# ------------------------------------------------------------------ two-variable comprehensions


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("[1, 2, 3].all(i, v, v == i + 1)", True),
        ("{'a': 1, 'b': 2}.exists(k, v, k == 'b' && v == 2)", True),
        ("[5, 7].existsOne(i, v, v == 7)", True),
        ("[5, 7].exists_one(v, v > 4)", False),
        ("[2, 4, 6].transformList(i, v, v / 2 + i) == [1, 3, 5]", True),
        ("[2, 4, 6].transformList(i, v, i != 1, v) == [2, 6]", True),
        ("{'a': 1}.transformMap(k, v, v * 10) == {'a': 10}", True),
        ("{'a': 1}.transformMapEntry(k, v, {v: k}) == {1: 'a'}", True),
    ],
)
def test_two_variable_comprehensions(text: str, expected: bool) -> None:
    assert bool(run(text, {})) is expected


def test_transform_map_entry_refuses_a_duplicate_key() -> None:
    with pytest.raises(CelEvaluationError, match="duplicate key"):
        run("{'a': 1, 'b': 1}.transformMapEntry(k, v, {v: k})", {})


def test_errors_in_a_transform_are_not_absorbed() -> None:
    with pytest.raises(CelEvaluationError, match="division by zero"):
        run("[2, 1, 0].transformList(i, v, 1 / v)", {})


# ------------------------------------------------------------------ costs


def test_nested_two_variable_comprehensions_are_estimated_and_refused() -> None:
    big = literal(600)
    with pytest.raises(CelCostEstimateError, match="exceeds the limit"):
        compile_expression(f"{big}.transformList(i, v, {big}.transformList(j, w, i + j)).size()")


def test_a_two_variable_comprehension_over_the_blackboard_pays_per_step() -> None:
    expression = compile_expression("L.transformList(i, v, L.exists(j, w, j == -1)).size() > 0")
    with pytest.raises(CelCostError, match="cel inline cost"):
        expression.evaluate({"L": ints(300)})
    assert bool(expression.evaluate({"L": ints(3)}))


def test_a_message_literal_pays_for_its_fields() -> None:
    small = compile_expression("btexec.v1.WorldObject{name: 'a'}")
    large = compile_expression("btexec.v1.WorldObject{name: s}")
    text = ct.StringType("a" * 80_000)
    with pytest.raises(CelCostError):
        large.evaluate({"s": text})
    assert small.evaluate({}) is not None


def test_a_message_literal_pays_for_nested_values_element_by_element() -> None:
    rows = ct.ListType([ints(100) for _ in range(100)])  # 10,000 ints in 100 lists
    expression = compile_expression("google.protobuf.ListValue{values: rows}")
    with pytest.raises(CelCostError, match="cel inline cost"):
        expression.evaluate({"rows": rows})
    small = ct.ListType([ints(2)])
    assert len(expression.evaluate({"rows": small})) == 1


def test_a_long_chain_of_unknown_names_names_the_first_one() -> None:
    chain = ".".join(f"n{i}" for i in range(300))
    expression = compile_expression(f"{chain} == 1")
    with pytest.raises(CelEvaluationError, match="unknown blackboard key 'n0'"):
        expression.evaluate({})

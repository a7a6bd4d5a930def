"""Task parameter assignments: path grammar, checks against the descriptor, conversions."""

from __future__ import annotations

import datetime
from typing import Any

import pytest
from btexec.server.assignments import (
    AssignmentError,
    ParameterPath,
    PathError,
    PathSegment,
    assign,
    check_path,
    parse_path,
)
from btexec.server.cel import compile_expression
from btexec.server.cel_values import message_to_cel
from celpy import celtypes as ct
from google.protobuf import json_format, wrappers_pb2

from tests.cel.messages import Legacy, Point, Sample, message_class

SAMPLE = message_class("Sample").DESCRIPTOR


def cel(text: str, **variables: Any) -> Any:
    """A celpy value, as the interpreter hands it over: the result of a CEL expression."""
    return compile_expression(text).evaluate(variables)


def assigned(path: str, value: Any, message: Any = None) -> Any:
    target = message if message is not None else Sample()
    parsed = parse_path(path)
    check_path(target.DESCRIPTOR, parsed)
    assign(target, parsed, value)
    return target


def _json(message: Any) -> Any:
    return json_format.MessageToDict(message)


# --------------------------------------------------------------------------- grammar


@pytest.mark.parametrize(
    ("text", "segments"),
    [
        ("a", [PathSegment("a")]),
        ("a.b.c", [PathSegment("a"), PathSegment("b"), PathSegment("c")]),
        ("a[3]", [PathSegment("a", 3)]),
        ("a[3].b", [PathSegment("a", 3), PathSegment("b")]),
        ("a[*]", [PathSegment("a", append=True)]),
        ("a.b[0].c[*]", [PathSegment("a"), PathSegment("b", 0), PathSegment("c", append=True)]),
        ("_x1[10]", [PathSegment("_x1", 10)]),
    ],
)
def test_parse_path_forms(text: str, segments: list[PathSegment]) -> None:
    path = parse_path(text)
    assert path == ParameterPath(text, tuple(segments))
    assert str(path) == text
    assert "".join(str(s) + "." for s in path.segments)[:-1] == text


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "parameter path is empty"),
        ("a..b", "parameter path 'a..b': expected a field name at position 3"),
        (".a", "parameter path '.a': expected a field name at position 1"),
        ("a.", "parameter path 'a.': expected a field name at position 3"),
        ("1a", "parameter path '1a': expected a field name at position 1"),
        ("a[", "parameter path 'a[': expected [number] or [*] at position 2"),
        ("a[x]", "parameter path 'a[x]': expected [number] or [*] at position 2"),
        ("a[-1]", "parameter path 'a[-1]': expected [number] or [*] at position 2"),
        ("a[1][2]", "parameter path 'a[1][2]': only one index per field is allowed"),
        ("a[*].b", "parameter path 'a[*].b': [*] (append) is allowed only at the end"),
        ("a b", "parameter path 'a b': unexpected ' ' at position 2"),
        ("a-b", "parameter path 'a-b': unexpected '-' at position 2"),
    ],
)
def test_parse_path_errors(text: str, message: str) -> None:
    with pytest.raises(PathError) as caught:
        parse_path(text)
    assert str(caught.value) == message


@pytest.mark.parametrize(
    "text", ["d", "point.x", "points[0].z", "points[*]", "values[2]", "values", "target.y"]
)
def test_check_path_accepts_paths_that_fit(text: str) -> None:
    check_path(SAMPLE, parse_path(text))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("valuse[0]", "parameter path 'valuse[0]': Sample has no field 'valuse'"),
        ("point.w", "parameter path 'point.w': Point has no field 'w'"),
        ("d[0]", "parameter path 'd[0]': Sample.d is not repeated, so it cannot be indexed"),
        ("point[*]", "parameter path 'point[*]': Sample.point is not repeated"),
        ("counts", "parameter path 'counts': Sample.counts is a map field"),
        ("by_id[1].x", "parameter path 'by_id[1].x': Sample.by_id is a map field"),
        ("points.x", "parameter path 'points.x': Sample.points is repeated; select an element"),
        ("d.x", "parameter path 'd.x': Sample.d is a double, it has no fields"),
        ("values[0].x", "parameter path 'values[0].x': Sample.values is a double, it has no"),
    ],
)
def test_check_path_errors(text: str, message: str) -> None:
    with pytest.raises(PathError) as caught:
        check_path(SAMPLE, parse_path(text))
    assert str(caught.value).startswith(message)


def test_assign_checks_the_path_too() -> None:
    with pytest.raises(PathError, match=r"Sample has no field 'nope'"):
        assign(Sample(), parse_path("nope"), ct.IntType(1))


# --------------------------------------------------------------------------- scalars


@pytest.mark.parametrize(
    ("path", "value", "expected"),
    [
        ("d", cel("1.5"), 1.5),
        ("d", cel("2"), 2.0),
        ("d", cel("3u"), 3.0),
        ("f", cel("0.5"), 0.5),
        ("i32", cel("-7"), -7),
        ("i32", cel("4.0"), 4),
        ("i64", cel("1700000000123456789"), 1700000000123456789),
        ("u32", cel("5u"), 5),
        ("u64", cel("5"), 5),
        ("s32", cel("-1"), -1),
        ("fx64", cel("8u"), 8),
        ("b", cel("1 < 2"), True),
        ("s", cel("'a' + 'b'"), "ab"),
        ("by", cel("b'\\x01'"), b"\x01"),
        ("color", cel("2"), 2),
        ("color", cel("'COLOR_RED'"), 1),
        ("label", cel("'x'"), "x"),
    ],
)
def test_scalar_fields_convert(path: str, value: Any, expected: Any) -> None:
    message = assigned(path, value)
    assert getattr(message, path) == expected
    assert type(getattr(message, path)) is type(expected)


@pytest.mark.parametrize(
    ("path", "value", "message"),
    [
        ("d", cel("'abc'"), "parameter 'd' expects double, got string 'abc'"),
        ("d", cel("true"), "parameter 'd' expects double, got bool true"),
        ("f", cel("1e300"), "parameter 'f' expects float, got double 1e+300 (out of range)"),
        ("i32", cel("1.5"), "parameter 'i32' expects int32, got double 1.5 (not a whole number)"),
        ("i32", cel("3000000000"), "parameter 'i32' expects int32, got int 3000000000 (out of"),
        ("i64", cel("'5'"), "parameter 'i64' expects int64, got string '5'"),
        ("u32", cel("-1"), "parameter 'u32' expects uint32, got int -1 (out of range)"),
        ("b", cel("1"), "parameter 'b' expects bool, got int 1"),
        ("b", cel("'true'"), "parameter 'b' expects bool, got string 'true'"),
        ("s", cel("1"), "parameter 's' expects string, got int 1"),
        ("s", cel("b'x'"), "parameter 's' expects string, got bytes b'x'"),
        ("by", cel("'x'"), "parameter 'by' expects bytes, got string 'x'"),
        ("color", cel("'PURPLE'"), "parameter 'color' expects btexec.test.cel.v1.Color, got"),
        ("color", cel("1.0"), "parameter 'color' expects btexec.test.cel.v1.Color, got double"),
        ("s", cel("[1]"), "parameter 's' expects string, got list"),
        ("d", None, "parameter 'd' expects double, got null"),
    ],
)
def test_scalar_type_mismatches_name_parameter_type_and_value(
    path: str, value: Any, message: str
) -> None:
    with pytest.raises(AssignmentError) as caught:
        assigned(path, value)
    assert str(caught.value).startswith(message)


def test_long_strings_are_shortened_in_errors() -> None:
    with pytest.raises(AssignmentError) as caught:
        assigned("d", ct.StringType("x" * 500))
    assert len(str(caught.value)) < 120


def test_closed_enum_rejects_unknown_numbers() -> None:
    assert assigned("mode", cel("2"), Legacy()).mode == 2
    with pytest.raises(AssignmentError, match=r"Mode has no such value"):
        assigned("mode", cel("7"), Legacy())


# --------------------------------------------------------------------------- paths


def test_nested_and_indexed_paths() -> None:
    message = Sample(values=[1.0, 2.0, 3.0])
    message.points.add()
    message.points.add()
    assigned("point.x", cel("0.5"), message)
    assigned("points[1].z", cel("2"), message)
    assigned("values[2]", cel("9"), message)
    assigned("values[*]", cel("10.5"), message)
    assigned("names[*]", cel("'n'"), message)
    assert message.point.x == 0.5
    assert message.points[1].z == 2.0 and message.points[0].z == 0.0
    assert list(message.values) == [1.0, 2.0, 9.0, 10.5]
    assert list(message.names) == ["n"]


def test_index_past_the_end_is_an_assignment_error() -> None:
    message = Sample(values=[1.0, 2.0])
    with pytest.raises(AssignmentError) as caught:
        assigned("values[2]", cel("1.0"), message)
    assert (
        str(caught.value)
        == "parameter 'values[2]': index 2 is past the end of 'values' (2 elements)"
    )
    with pytest.raises(AssignmentError, match=r"index 0 is past the end of 'points' \(0 elements"):
        assigned("points[0].x", cel("1.0"))


def test_whole_repeated_fields_from_lists() -> None:
    message = assigned("values", cel("[1, 2.5, 3u]"), Sample(values=[9.0]))
    assert list(message.values) == [1.0, 2.5, 3.0]
    message = assigned("points", cel("[{'x': 1.0}, {'y': 2}]"))
    assert [(p.x, p.y) for p in message.points] == [(1.0, 0.0), (0.0, 2.0)]
    with pytest.raises(AssignmentError, match=r"^parameter 'values\[1\]' expects double, got"):
        assigned("values", cel("[1.0, 'x']"))
    with pytest.raises(AssignmentError, match=r"^parameter 'values' expects list of double, got"):
        assigned("values", cel("1.0"))


def test_messages_from_maps_and_converted_messages() -> None:
    message = assigned("point", cel("{'x': 1.0, 'z': 3}"))
    assert (message.point.x, message.point.y, message.point.z) == (1.0, 0.0, 3.0)
    source = {"pose": message_to_cel(Point(x=4.0, y=5.0))}
    message = assigned("target", cel("pose", **source))
    assert message.WhichOneof("choice") == "target" and message.target.y == 5.0
    message = assigned("points[*]", cel("pose", **source), Sample())
    assert message.points[0].x == 4.0
    with pytest.raises(AssignmentError, match=r"^parameter 'point': Point has no field 'q'"):
        assigned("point", cel("{'q': 1.0}"))
    with pytest.raises(AssignmentError, match=r"^parameter 'point.x' expects double, got string"):
        assigned("point", cel("{'x': 'one'}"))
    with pytest.raises(AssignmentError, match=r"expects btexec.test.cel.v1.Point, got btexec.test"):
        assigned("point", message_to_cel(Sample()))
    with pytest.raises(AssignmentError, match=r"expects btexec.test.cel.v1.Point, got int 1"):
        assigned("point", cel("1"))


def test_map_fields_inside_a_message_value() -> None:
    message = assigned("target", cel("{'x': 1.0}"))
    assert message.target.x == 1.0
    holder = message_class("Sample")()
    holder.counts["a"] = 1
    restored = assigned("point", message_to_cel(Point(x=2.0)), holder)
    assert restored.counts["a"] == 1 and restored.point.x == 2.0


def test_wrapper_and_well_known_fields() -> None:
    message = assigned("maybe_int", cel("5"))
    assert message.HasField("maybe_int") and message.maybe_int.value == 5
    message = assigned("maybe_int", None, message)
    assert not message.HasField("maybe_int")
    assert assigned("maybe_double", cel("2")).maybe_double.value == 2.0
    with pytest.raises(AssignmentError, match=r"^parameter 'maybe_bool' expects bool, got int 1"):
        assigned("maybe_bool", cel("1"))
    message = assigned("stamp", cel("timestamp('2024-01-02T03:04:05Z')"))
    assert message.stamp.ToDatetime(tzinfo=datetime.UTC) == datetime.datetime(
        2024, 1, 2, 3, 4, 5, tzinfo=datetime.UTC
    )
    assert assigned("took", cel("duration('1.5s')")).took.ToTimedelta().total_seconds() == 1.5
    with pytest.raises(AssignmentError, match=r"^parameter 'took' expects duration, got string"):
        assigned("took", cel("'1s'"))
    message = assigned("meta", cel("{'a': 1, 'b': [true, 'x']}"))
    assert json_format.MessageToDict(message.meta) == {"a": 1.0, "b": [True, "x"]}
    with pytest.raises(AssignmentError, match=r"^parameter 'meta' expects map, got list"):
        assigned("meta", cel("[1]"))
    assert assigned("anything", cel("'v'")).anything.string_value == "v"
    assert assigned("anything", None).anything.WhichOneof("kind") == "null_value"
    assert _json(assigned("list", cel("[1, 'a']")).list) == [1.0, "a"]


def test_any_fields_pack_messages_and_values() -> None:
    message = assigned("payload", message_to_cel(Point(z=1.0)))
    point = Point()
    assert message.payload.Unpack(point) and point.z == 1.0
    message = assigned("payload", cel("7"))
    number = wrappers_pb2.Int64Value()
    assert message.payload.Unpack(number) and number.value == 7

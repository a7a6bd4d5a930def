"""Descriptor-driven protobuf <-> celpy conversion."""

from __future__ import annotations

import datetime
import math
from typing import Any

import pytest
from btexec.server.cel import compile_expression
from btexec.server.cel_values import (
    ConversionError,
    MessageValue,
    OpaqueAny,
    cel_to_any,
    cel_to_value,
    cel_type_name,
    message_to_cel,
)
from btexec.v1 import behavior_tree_pb2
from celpy import celtypes as ct
from google.protobuf import (
    any_pb2,
    duration_pb2,
    json_format,
    struct_pb2,
    timestamp_pb2,
    wrappers_pb2,
)

from tests.cel.messages import Legacy, Point, Sample, message_class


def test_scalars_keep_snake_case_names_and_cel_types() -> None:
    message = Sample(
        d=1.5, f=0.25, i32=-3, i64=1_700_000_000_123_456_789, u32=3, u64=2**64 - 1,
        s32=-4, s64=-5, fx32=6, fx64=7, sfx32=-8, sfx64=-9, b=True, s="text", by=b"\x00\xff",
        color=2,
    )  # fmt: skip
    value = message_to_cel(message)
    assert isinstance(value, MessageValue)
    assert value.type_name == "btexec.test.cel.v1.Sample"
    expected_types = {
        "d": ct.DoubleType, "f": ct.DoubleType, "i32": ct.IntType, "i64": ct.IntType,
        "u32": ct.UintType, "u64": ct.UintType, "s32": ct.IntType, "s64": ct.IntType,
        "fx32": ct.UintType, "fx64": ct.UintType, "sfx32": ct.IntType, "sfx64": ct.IntType,
        "b": ct.BoolType, "s": ct.StringType, "by": ct.BytesType, "color": ct.IntType,
    }  # fmt: skip
    assert {name: type(item) for name, item in value.items()} == expected_types
    assert value["i64"] == 1_700_000_000_123_456_789  # not the string JSON would give
    assert value["u64"] == 2**64 - 1
    assert value["color"] == 2  # the enum's number, not "COLOR_GREEN"
    assert value["by"] == b"\x00\xff"


def test_json_format_is_the_road_not_taken() -> None:
    as_json = json_format.MessageToDict(Sample(i64=5, color=2, maybe_int={"value": 1}))
    assert as_json == {"i64": "5", "color": "COLOR_GREEN", "maybeInt": "1"}
    value = message_to_cel(Sample(i64=5, color=2, maybe_int={"value": 1}))
    assert (value["i64"], value["color"], value["maybe_int"]) == (5, 2, 1)


def test_only_present_fields_are_stored() -> None:
    value = message_to_cel(Sample(d=0.0, s="", point=Point(), maybe_int={}))
    assert set(value) == {"point", "maybe_int"}
    assert value["point"] == MessageValue(Point().DESCRIPTOR, {})
    assert value["maybe_int"] == 0


def test_repeated_map_and_nested_fields() -> None:
    message = Sample(values=[1.0, 2.5], names=["a", "b"], colors=[1, 2])
    message.points.add(x=1.0)
    message.counts["a"] = 3
    message.by_id[7].y = 2.0
    value = message_to_cel(message)
    assert value["values"] == [1.0, 2.5] and isinstance(value["values"], ct.ListType)
    assert [type(v) for v in value["names"]] == [ct.StringType, ct.StringType]
    assert value["colors"] == [1, 2]
    assert isinstance(value["points"][0], MessageValue) and value["points"][0]["x"] == 1.0
    counts = value["counts"]
    assert isinstance(counts, ct.MapType) and counts == {"a": 3}
    assert type(next(iter(counts.values()))) is ct.IntType
    key = next(iter(value["by_id"]))
    assert type(key) is ct.IntType and key == 7
    assert value["by_id"][key]["y"] == 2.0


def test_well_known_types_inside_messages() -> None:
    message = Sample(maybe_string=wrappers_pb2.StringValue(value="w"))
    message.stamp.FromDatetime(datetime.datetime(2024, 5, 6, 7, 8, 9, 123456, tzinfo=datetime.UTC))
    message.stamp.nanos += 789  # below celpy's microsecond precision
    message.took.FromTimedelta(datetime.timedelta(seconds=-1.5))
    message.meta.update({"n": 1, "l": [True, "x"], "o": {"k": None}})
    message.anything.number_value = 3
    message.list.extend([1, "two"])
    value = message_to_cel(message)
    assert value["maybe_string"] == "w" and type(value["maybe_string"]) is ct.StringType
    stamp = value["stamp"]
    assert isinstance(stamp, ct.TimestampType)
    assert stamp == datetime.datetime(2024, 5, 6, 7, 8, 9, 123456, tzinfo=datetime.UTC)
    assert isinstance(value["took"], ct.DurationType)
    assert value["took"] == datetime.timedelta(seconds=-1.5)
    meta = value["meta"]
    assert isinstance(meta, ct.MapType)
    assert type(meta["n"]) is ct.DoubleType and meta["n"] == 1.0
    assert meta["l"] == [True, "x"] and type(meta["l"][0]) is ct.BoolType
    assert meta["o"]["k"] is None
    assert value["anything"] == 3.0 and value["list"] == [1.0, "two"]


@pytest.mark.parametrize(
    ("message", "expected", "kind"),
    [
        (wrappers_pb2.Int64Value(value=2), 2, ct.IntType),
        (wrappers_pb2.Int32Value(value=-2), -2, ct.IntType),
        (wrappers_pb2.UInt64Value(value=2), 2, ct.UintType),
        (wrappers_pb2.UInt32Value(value=2), 2, ct.UintType),
        (wrappers_pb2.DoubleValue(value=0.5), 0.5, ct.DoubleType),
        (wrappers_pb2.FloatValue(value=0.5), 0.5, ct.DoubleType),
        (wrappers_pb2.BoolValue(value=True), True, ct.BoolType),
        (wrappers_pb2.StringValue(value="s"), "s", ct.StringType),
        (wrappers_pb2.BytesValue(value=b"b"), b"b", ct.BytesType),
        (duration_pb2.Duration(seconds=3), datetime.timedelta(seconds=3), ct.DurationType),
        (struct_pb2.Value(string_value="v"), "v", ct.StringType),
        (struct_pb2.Value(null_value=struct_pb2.NULL_VALUE), None, type(None)),
    ],
)
def test_top_level_well_known_types_become_plain_values(
    message: Any, expected: Any, kind: type
) -> None:
    value = message_to_cel(message)
    assert type(value) is kind
    assert value == expected


def test_top_level_timestamp_struct_and_list_value() -> None:
    assert message_to_cel(timestamp_pb2.Timestamp(seconds=60)) == datetime.datetime(
        1970, 1, 1, 0, 1, tzinfo=datetime.UTC
    )
    struct = struct_pb2.Struct()
    struct.update({"a": 1})
    assert message_to_cel(struct) == {"a": 1.0}
    values = struct_pb2.ListValue()
    values.extend([1, 2])
    converted = message_to_cel(values)
    assert isinstance(converted, ct.ListType) and converted == [1.0, 2.0]


def test_any_is_unpacked_with_the_resolver_or_the_default_pool() -> None:
    packed = any_pb2.Any()
    packed.Pack(Point(x=3.0))
    assert message_to_cel(packed) == MessageValue(Point().DESCRIPTOR, {ct.StringType("x"): 3.0})
    seen: list[str] = []

    def resolve(item: any_pb2.Any) -> Any:
        seen.append(item.type_url)
        target = Point()
        item.Unpack(target)
        target.y = 1.0
        return target

    value = message_to_cel(Sample(payload=packed), resolve_any=resolve)
    assert seen == ["type.googleapis.com/btexec.test.cel.v1.Point"]
    assert value["payload"]["y"] == 1.0
    wrapped = any_pb2.Any()
    wrapped.Pack(wrappers_pb2.Int64Value(value=5))
    assert message_to_cel(wrapped) == 5 and type(message_to_cel(wrapped)) is ct.IntType


def test_any_of_an_unknown_type_is_a_clear_error() -> None:
    packed = any_pb2.Any(type_url="type.googleapis.com/no.such.Type", value=b"")
    with pytest.raises(ConversionError, match=r"cannot unpack Any of type .*no.such.Type"):
        message_to_cel(packed)


def test_an_any_naming_no_type_stays_an_any_compared_by_its_bytes() -> None:
    first = message_to_cel(Sample(payload=any_pb2.Any(value=b"\x08\x01")))
    same_bytes = message_to_cel(Sample(payload=any_pb2.Any(value=b"\x08\x01")))
    other = message_to_cel(Sample(payload=any_pb2.Any(value=b"\x08\x02")))
    payload = first["payload"]
    assert isinstance(payload, OpaqueAny) and cel_type_name(payload) == "google.protobuf.Any"
    assert cel_to_any(payload) == any_pb2.Any(value=b"\x08\x01")  # written back as it came
    expression = compile_expression("a == b")
    assert bool(expression.evaluate({"a": first, "b": same_bytes}))
    assert not bool(expression.evaluate({"a": first, "b": other}))


def test_real_api_messages_convert() -> None:
    node = behavior_tree_pb2.Node(id=7, name="n", state=behavior_tree_pb2.NODE_STATE_RUNNING)
    node.task.call_behavior.skill_id = "echo"
    value = message_to_cel(node)
    assert value["id"] == 7 and type(value["id"]) is ct.UintType
    assert value["state"] == behavior_tree_pb2.NODE_STATE_RUNNING
    assert value["task"]["call_behavior"]["skill_id"] == "echo"


def test_proto2_defaults_come_from_the_descriptor() -> None:
    value = message_to_cel(Legacy())
    assert dict(value) == {}
    from btexec.server.cel import compile_expression

    assert compile_expression("m.n == 5 && m.mode == 1").evaluate_bool({"m": value})
    assert compile_expression("!has(m.n)").evaluate_bool({"m": value})
    assert compile_expression("has(m.n)").evaluate_bool({"m": message_to_cel(Legacy(n=5))})


def _json(message: Any) -> Any:
    return json_format.MessageToDict(message)


# --------------------------------------------------------------------------- reverse


@pytest.mark.parametrize(
    ("value", "name"),
    [
        (ct.BoolType(True), "bool"),
        (ct.IntType(1), "int"),
        (ct.UintType(1), "uint"),
        (ct.DoubleType(1.0), "double"),
        (ct.StringType("s"), "string"),
        (ct.BytesType(b"b"), "bytes"),
        (None, "null_type"),
        (ct.ListType([]), "list"),
        (ct.MapType({}), "map"),
        (ct.TimestampType("2024-01-01T00:00:00Z"), "google.protobuf.Timestamp"),
        (ct.DurationType("1s"), "google.protobuf.Duration"),
        (ct.IntType, "type"),
        (True, "bool"),
        (1.5, "double"),
    ],
)
def test_cel_type_name(value: Any, name: str) -> None:
    assert cel_type_name(value) == name


def test_cel_type_name_of_a_message() -> None:
    assert cel_type_name(message_to_cel(Point())) == "btexec.test.cel.v1.Point"


def test_cel_to_value_is_json_like() -> None:
    value = cel_to_value(
        ct.MapType(
            {
                ct.StringType("i"): ct.IntType(3),
                ct.StringType("big"): ct.IntType(2**60),
                ct.StringType("d"): ct.DoubleType(0.5),
                ct.StringType("b"): ct.BoolType(False),
                ct.StringType("s"): ct.StringType("x"),
                ct.StringType("by"): ct.BytesType(b"\x01\x02"),
                ct.StringType("n"): None,
                ct.StringType("l"): ct.ListType([ct.IntType(1), ct.StringType("a")]),
                ct.StringType("t"): ct.TimestampType("2024-01-02T03:04:05Z"),
                ct.StringType("dur"): ct.DurationType("1.5s"),
                ct.IntType(7): ct.StringType("int key"),
            }
        )
    )
    assert json_format.MessageToDict(value) == {
        "i": 3.0,
        "big": str(2**60),
        "d": 0.5,
        "b": False,
        "s": "x",
        "by": "AQI=",
        "n": None,
        "l": [1.0, "a"],
        "t": "2024-01-02T03:04:05Z",
        "dur": "1.5s",
        "7": "int key",
    }
    assert cel_to_value(message_to_cel(Point(x=1.0))).struct_value["x"] == 1.0
    assert cel_to_value(ct.IntType).string_value == "int"
    assert math.isnan(cel_to_value(ct.DoubleType(math.nan)).number_value)


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (ct.BoolType(True), wrappers_pb2.BoolValue(value=True)),
        (ct.IntType(-2), wrappers_pb2.Int64Value(value=-2)),
        (ct.UintType(2), wrappers_pb2.UInt64Value(value=2)),
        (ct.DoubleType(2.5), wrappers_pb2.DoubleValue(value=2.5)),
        (ct.StringType("s"), wrappers_pb2.StringValue(value="s")),
        (ct.BytesType(b"b"), wrappers_pb2.BytesValue(value=b"b")),
        (ct.DurationType("90s"), duration_pb2.Duration(seconds=90)),
        (ct.TimestampType("1970-01-01T00:01:00Z"), timestamp_pb2.Timestamp(seconds=60)),
        (None, struct_pb2.Value(null_value=struct_pb2.NULL_VALUE)),
    ],
)
def test_cel_to_any_packs_the_matching_message(value: Any, message: Any) -> None:
    packed = cel_to_any(value)
    assert packed.type_url == f"type.googleapis.com/{message.DESCRIPTOR.full_name}"
    unpacked = type(message)()
    assert packed.Unpack(unpacked)
    assert unpacked == message


def test_cel_to_any_lists_maps_and_messages() -> None:
    packed = cel_to_any(ct.ListType([ct.IntType(1), ct.StringType("a")]))
    values = struct_pb2.ListValue()
    assert packed.Unpack(values) and _json(values) == [1.0, "a"]
    packed = cel_to_any(ct.MapType({ct.StringType("k"): ct.BoolType(True)}))
    struct = struct_pb2.Struct()
    assert packed.Unpack(struct) and dict(struct) == {"k": True}
    original = Sample(d=1.5, i64=-(2**62), color=1, names=["a"], point=Point(z=2.0))
    original.counts["x"] = 4
    original.payload.Pack(Point(x=1.0))
    packed = cel_to_any(message_to_cel(original))
    assert packed.type_url.endswith("/btexec.test.cel.v1.Sample")
    restored = message_class("Sample")()
    assert packed.Unpack(restored)
    assert restored == original


def test_cel_to_any_rejects_what_it_cannot_store() -> None:
    with pytest.raises(ConversionError, match=r"cannot store a CEL type on the blackboard"):
        cel_to_any(ct.IntType)


def test_a_resolver_error_becomes_a_conversion_error() -> None:
    def resolve(item: any_pb2.Any) -> Any:
        raise KeyError(item.type_url)

    packed = any_pb2.Any()
    packed.Pack(Point(x=1.0))
    with pytest.raises(ConversionError, match=r"cannot unpack Any of type .*btexec.test.cel.v1"):
        message_to_cel(Sample(payload=packed), resolve_any=resolve)


def test_an_unreadable_blackboard_value_is_an_evaluation_error() -> None:
    from btexec.server.cel import CelEvaluationError, compile_expression

    class Board(dict[str, Any]):
        def __getitem__(self, key: str) -> Any:
            raise ConversionError("cannot unpack Any of type 'x': the type is not known")

    with pytest.raises(CelEvaluationError, match=r"^cannot unpack Any of type 'x'"):
        compile_expression("m.x > 1").evaluate(Board())

"""Test-only protobuf messages, built at run time (no .proto in protos/).

``Sample`` (proto3) has a field of every kind CEL conversion must handle; ``Legacy`` (proto2)
has a closed enum and a custom default.
"""

from __future__ import annotations

from typing import Any

from google.protobuf import (
    any_pb2,
    descriptor_pb2,
    descriptor_pool,
    duration_pb2,
    message_factory,
    struct_pb2,
    timestamp_pb2,
    wrappers_pb2,
)

PACKAGE = "btexec.test.cel.v1"
_F = descriptor_pb2.FieldDescriptorProto
_OPT = _F.LABEL_OPTIONAL
_REP = _F.LABEL_REPEATED

# Make sure the well-known types are in the default pool before files depend on them.
_WKT = (any_pb2, duration_pb2, struct_pb2, timestamp_pb2, wrappers_pb2)


def _add(message: Any, name: str, number: int, kind: int, type_name: str = "", **kw: Any) -> None:
    field = message.field.add(name=name, number=number, type=kind, label=kw.pop("label", _OPT))
    if type_name:
        field.type_name = type_name
    for key, value in kw.items():
        setattr(field, key, value)


def _map_entry(
    message: Any, name: str, key_kind: int, value_kind: int, value_type: str = ""
) -> str:
    entry = message.nested_type.add(name=name)
    entry.options.map_entry = True
    _add(entry, "key", 1, key_kind)
    _add(entry, "value", 2, value_kind, value_type)
    return f".{PACKAGE}.{message.name}.{name}"


def _build() -> None:
    pool = descriptor_pool.Default()
    try:
        pool.FindFileByName("btexec/test/cel/v1/sample.proto")
        return
    except KeyError:
        pass
    f = descriptor_pb2.FileDescriptorProto(
        name="btexec/test/cel/v1/sample.proto", package=PACKAGE, syntax="proto3"
    )
    f.dependency.extend(
        [
            "google/protobuf/any.proto",
            "google/protobuf/duration.proto",
            "google/protobuf/struct.proto",
            "google/protobuf/timestamp.proto",
            "google/protobuf/wrappers.proto",
        ]
    )
    color = f.enum_type.add(name="Color")
    for number, name in enumerate(("COLOR_UNSPECIFIED", "COLOR_RED", "COLOR_GREEN")):
        color.value.add(name=name, number=number)
    point = f.message_type.add(name="Point")
    for number, name in enumerate(("x", "y", "z"), start=1):
        _add(point, name, number, _F.TYPE_DOUBLE)

    s = f.message_type.add(name="Sample")
    scalars = [
        ("d", _F.TYPE_DOUBLE),
        ("f", _F.TYPE_FLOAT),
        ("i32", _F.TYPE_INT32),
        ("i64", _F.TYPE_INT64),
        ("u32", _F.TYPE_UINT32),
        ("u64", _F.TYPE_UINT64),
        ("s32", _F.TYPE_SINT32),
        ("s64", _F.TYPE_SINT64),
        ("fx32", _F.TYPE_FIXED32),
        ("fx64", _F.TYPE_FIXED64),
        ("sfx32", _F.TYPE_SFIXED32),
        ("sfx64", _F.TYPE_SFIXED64),
        ("b", _F.TYPE_BOOL),
        ("s", _F.TYPE_STRING),
        ("by", _F.TYPE_BYTES),
    ]
    for number, (name, kind) in enumerate(scalars, start=1):
        _add(s, name, number, kind)
    pkg = f".{PACKAGE}"
    _add(s, "color", 16, _F.TYPE_ENUM, f"{pkg}.Color")
    _add(s, "point", 17, _F.TYPE_MESSAGE, f"{pkg}.Point")
    _add(s, "points", 18, _F.TYPE_MESSAGE, f"{pkg}.Point", label=_REP)
    _add(s, "values", 19, _F.TYPE_DOUBLE, label=_REP)
    _add(s, "names", 20, _F.TYPE_STRING, label=_REP)
    counts = _map_entry(s, "CountsEntry", _F.TYPE_STRING, _F.TYPE_INT64)
    _add(s, "counts", 21, _F.TYPE_MESSAGE, counts, label=_REP)
    by_id = _map_entry(s, "ByIdEntry", _F.TYPE_INT32, _F.TYPE_MESSAGE, f"{pkg}.Point")
    _add(s, "by_id", 22, _F.TYPE_MESSAGE, by_id, label=_REP)
    _add(s, "maybe_int", 23, _F.TYPE_MESSAGE, ".google.protobuf.Int64Value")
    _add(s, "maybe_bool", 24, _F.TYPE_MESSAGE, ".google.protobuf.BoolValue")
    _add(s, "maybe_string", 25, _F.TYPE_MESSAGE, ".google.protobuf.StringValue")
    _add(s, "maybe_double", 26, _F.TYPE_MESSAGE, ".google.protobuf.DoubleValue")
    _add(s, "stamp", 27, _F.TYPE_MESSAGE, ".google.protobuf.Timestamp")
    _add(s, "took", 28, _F.TYPE_MESSAGE, ".google.protobuf.Duration")
    _add(s, "meta", 29, _F.TYPE_MESSAGE, ".google.protobuf.Struct")
    _add(s, "anything", 30, _F.TYPE_MESSAGE, ".google.protobuf.Value")
    _add(s, "list", 31, _F.TYPE_MESSAGE, ".google.protobuf.ListValue")
    _add(s, "payload", 32, _F.TYPE_MESSAGE, ".google.protobuf.Any")
    s.oneof_decl.add(name="choice")
    _add(s, "label", 33, _F.TYPE_STRING, oneof_index=0)
    _add(s, "target", 34, _F.TYPE_MESSAGE, f"{pkg}.Point", oneof_index=0)
    _add(s, "colors", 35, _F.TYPE_ENUM, f"{pkg}.Color", label=_REP)
    pool.Add(f)

    legacy_file = descriptor_pb2.FileDescriptorProto(
        name="btexec/test/cel/v1/legacy.proto", package=PACKAGE, syntax="proto2"
    )
    mode = legacy_file.enum_type.add(name="Mode")
    mode.value.add(name="MODE_A", number=1)
    mode.value.add(name="MODE_B", number=2)
    legacy = legacy_file.message_type.add(name="Legacy")
    _add(legacy, "n", 1, _F.TYPE_INT32, default_value="5")
    _add(legacy, "mode", 2, _F.TYPE_ENUM, f"{pkg}.Mode")
    _add(legacy, "name", 3, _F.TYPE_STRING)
    pool.Add(legacy_file)


def message_class(name: str) -> Any:
    """The generated class of ``btexec.test.cel.v1.<name>``."""
    _build()
    descriptor = descriptor_pool.Default().FindMessageTypeByName(f"{PACKAGE}.{name}")
    return message_factory.GetMessageClass(descriptor)


def Sample(**fields: Any) -> Any:
    return message_class("Sample")(**fields)


def Point(**fields: Any) -> Any:
    return message_class("Point")(**fields)


def Legacy(**fields: Any) -> Any:
    return message_class("Legacy")(**fields)

"""Filling a skill's parameter message from keyword arguments, checked as they come.

Plain values are written into the message (after a type and range check);
blackboard references and CEL expressions are not: each becomes an assignment
(parameter path <- CEL) that the executive evaluates when the Task starts. Paths
follow the grammar ``a``, ``a.b.c``, ``a[3]``, ``a[3].b``. A reference in a list
keeps a placeholder element at its index so the path exists.
Every error names the skill, the parameter path and the expected type.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from datetime import datetime, timedelta
from typing import cast

from btexec.client.blackboard_value import (
    BlackboardValue,
    CelExpression,
    Shape,
    descriptor_of,
    message_type_of,
    shape_of,
    shape_of_element,
    shape_of_field,
)
from btexec.v1 import scalars
from google.protobuf import duration_pb2, struct_pb2, timestamp_pb2
from google.protobuf.descriptor import EnumDescriptor, FieldDescriptor, OneofDescriptor
from google.protobuf.message import Message

_TYPE_NAMES = {
    FieldDescriptor.TYPE_DOUBLE: "double",
    FieldDescriptor.TYPE_FLOAT: "float",
    FieldDescriptor.TYPE_INT32: "int32",
    FieldDescriptor.TYPE_SINT32: "sint32",
    FieldDescriptor.TYPE_SFIXED32: "sfixed32",
    FieldDescriptor.TYPE_INT64: "int64",
    FieldDescriptor.TYPE_SINT64: "sint64",
    FieldDescriptor.TYPE_SFIXED64: "sfixed64",
    FieldDescriptor.TYPE_UINT32: "uint32",
    FieldDescriptor.TYPE_FIXED32: "fixed32",
    FieldDescriptor.TYPE_UINT64: "uint64",
    FieldDescriptor.TYPE_FIXED64: "fixed64",
    FieldDescriptor.TYPE_BOOL: "bool",
    FieldDescriptor.TYPE_STRING: "string",
    FieldDescriptor.TYPE_BYTES: "bytes",
}
WRAPPERS = frozenset(
    f"google.protobuf.{name}Value"
    for name in ("Double", "Float", "Int64", "UInt64", "Int32", "UInt32", "Bool", "String", "Bytes")
)
_NUMERIC = frozenset({"int", "uint", "double"})

Reference = BlackboardValue | CelExpression


def is_map(field: FieldDescriptor) -> bool:
    entry = field.message_type
    return bool(field.is_repeated and entry is not None and entry.GetOptions().map_entry)


def _enum_of(field: FieldDescriptor) -> EnumDescriptor:
    return cast(EnumDescriptor, field.enum_type)


def _synthetic(oneof: OneofDescriptor) -> bool:
    """A proto3 `optional` field's own oneof, which is no real choice."""
    return len(oneof.fields) == 1 and oneof.name.startswith("_")


def _enum_names(enum: EnumDescriptor) -> str:
    return ", ".join(value.name for value in enum.values)


def single_type_name(field: FieldDescriptor) -> str:
    """The proto type of one element of the field, for messages and signatures."""
    if field.type == FieldDescriptor.TYPE_MESSAGE:
        return message_type_of(field).full_name
    if field.type == FieldDescriptor.TYPE_ENUM:
        enum = _enum_of(field)
        return f"enum {enum.full_name} ({_enum_names(enum)})"
    return _TYPE_NAMES.get(field.type, "value")


def type_name(field: FieldDescriptor) -> str:
    """The proto type of the field as a person reads it: "double", "list of string", ..."""
    if is_map(field):
        entry = message_type_of(field)
        key, value = entry.fields_by_name["key"], entry.fields_by_name["value"]
        return f"map of {single_type_name(key)} to {single_type_name(value)}"
    if field.is_repeated:
        return f"list of {single_type_name(field)}"
    return single_type_name(field)


def _got(value: object) -> str:
    text = repr(value)
    if len(text) > 40:
        text = text[:37] + "..."
    return f"{type(value).__name__} {text}"


class _Filler:
    def __init__(self, skill: str) -> None:
        self.skill = skill
        self.assignments: dict[str, str] = {}

    def _type_error(self, path: str, expected: str, value: object) -> TypeError:
        return TypeError(f"{self.skill}: parameter {path!r} expects {expected}, got {_got(value)}")

    def fields(self, message: Message, values: Mapping[str, object], prefix: str) -> None:
        descriptor = descriptor_of(message)
        chosen: dict[str, str] = {}
        for name, value in values.items():
            path = f"{prefix}{name}"
            field = descriptor.fields_by_name.get(name) if isinstance(name, str) else None
            if field is None:
                names = ", ".join(sorted(descriptor.fields_by_name)) or "none"
                raise TypeError(
                    f"{self.skill}: unknown parameter {path!r} "
                    f"({descriptor.full_name} has: {names})"
                )
            oneof = field.containing_oneof
            if oneof is not None and not _synthetic(oneof) and value is not None:
                if oneof.name in chosen:
                    raise ValueError(
                        f"{self.skill}: parameters {prefix + chosen[oneof.name]!r} and {path!r} "
                        f"are both in oneof {oneof.name!r}; give only one"
                    )
                chosen[oneof.name] = name
            self.field(message, field, value, path)

    def field(self, message: Message, field: FieldDescriptor, value: object, path: str) -> None:
        if value is None:
            message.ClearField(field.name)
            return
        if isinstance(value, BlackboardValue | CelExpression):
            if is_map(field):
                raise ValueError(
                    f"{self.skill}: parameter {path!r} is a map field; map fields cannot take "
                    "a blackboard reference (assignment paths have no map keys)"
                )
            self.reference(field, value, path, element=False)
            return
        if is_map(field):
            self.map(message, field, value, path)
        elif field.is_repeated:
            self.repeated(message, field, value, path)
        elif field.type == FieldDescriptor.TYPE_MESSAGE:
            self.message(getattr(message, field.name), value, path)
        else:
            setattr(message, field.name, self.scalar(field, value, path))

    def reference(
        self, field: FieldDescriptor, value: Reference, path: str, *, element: bool
    ) -> None:
        if isinstance(value, BlackboardValue):
            expected = shape_of_element(field) if element else shape_of_field(field)
            actual = shape_of(value)
            if not _compatible(expected, actual):
                what = type_name(field) if not element else single_type_name(field)
                raise TypeError(
                    f"{self.skill}: parameter {path!r} expects {what}, but the blackboard "
                    f"value {value} is {actual.describe()}"
                )
        self.assignments[path] = str(value)

    def repeated(self, message: Message, field: FieldDescriptor, value: object, path: str) -> None:
        if isinstance(value, str | bytes | Mapping | Message) or not isinstance(value, Iterable):
            raise self._type_error(path, type_name(field), value)
        container = getattr(message, field.name)
        del container[:]
        for index, item in enumerate(value):
            item_path = f"{path}[{index}]"
            if item is None:
                raise self._type_error(item_path, single_type_name(field), item)
            if isinstance(item, BlackboardValue | CelExpression):
                self.reference(field, item, item_path, element=True)
                if field.type == FieldDescriptor.TYPE_MESSAGE:
                    container.add()
                else:
                    container.append(_zero(field))
            elif field.type == FieldDescriptor.TYPE_MESSAGE:
                self.message(container.add(), item, item_path)
            else:
                container.append(self.scalar(field, item, item_path))

    def map(self, message: Message, field: FieldDescriptor, value: object, path: str) -> None:
        if not isinstance(value, Mapping):
            raise self._type_error(path, type_name(field), value)
        entry = message_type_of(field)
        key_field, value_field = entry.fields_by_name["key"], entry.fields_by_name["value"]
        container = getattr(message, field.name)
        container.clear()
        for key, item in value.items():
            item_path = f"{path}[{json.dumps(key) if isinstance(key, str) else key}]"
            checked_key = self.scalar(key_field, key, f"{path} (a key)")
            if isinstance(item, BlackboardValue | CelExpression):
                raise ValueError(
                    f"{self.skill}: parameter {item_path!r}: map values cannot be blackboard "
                    "references"
                )
            if value_field.type == FieldDescriptor.TYPE_MESSAGE:
                self.message(container[checked_key], item, item_path)
            else:
                container[checked_key] = self.scalar(value_field, item, item_path)

    def message(self, target: Message, value: object, path: str) -> None:
        descriptor = descriptor_of(target)
        name = descriptor.full_name
        target.SetInParent()
        if isinstance(value, Message):
            if value.DESCRIPTOR.full_name != name:
                raise self._type_error(path, f"a {name} message", value)
            # Same type, maybe from another pool: copy through the wire format.
            target.Clear()
            target.MergeFromString(value.SerializeToString())
            return
        try:
            if name in WRAPPERS and not isinstance(value, Mapping):
                field = descriptor.fields_by_name["value"]
                # one of nine wrapper classes, whose value field's type scalar() checked
                target.value = self.scalar(field, value, path)  # type: ignore[attr-defined]  # a wrapper
                return
            if name == "google.protobuf.Duration" and _is_seconds(value):
                seconds = value.total_seconds() if isinstance(value, timedelta) else value
                nanoseconds = round(float(cast(float, seconds)) * 1e9)
                cast(duration_pb2.Duration, target).FromNanoseconds(nanoseconds)
                return
            if name == "google.protobuf.Timestamp" and isinstance(value, datetime):
                cast(timestamp_pb2.Timestamp, target).FromDatetime(value)
                return
            if name == "google.protobuf.Struct" and isinstance(value, Mapping):
                cast(struct_pb2.Struct, target).update(value)
                return
            if name == "google.protobuf.ListValue" and isinstance(value, list | tuple):
                cast(struct_pb2.ListValue, target).extend(value)
                return
            if name == "google.protobuf.Value":
                _set_value(cast(struct_pb2.Value, target), value)
                return
        except (TypeError, ValueError) as error:
            raise TypeError(f"{self.skill}: parameter {path!r} ({name}): {error}") from None
        if isinstance(value, Mapping):
            self.fields(target, value, f"{path}.")
            return
        raise self._type_error(path, f"{name} (a message or a dict of its fields)", value)

    def scalar(self, field: FieldDescriptor, value: object, path: str) -> object:
        kind = field.type
        if kind == FieldDescriptor.TYPE_BOOL:
            if isinstance(value, bool):
                return value
        elif kind in scalars.INTEGERS:
            if isinstance(value, int) and not isinstance(value, bool):
                values = scalars.INTEGERS[kind]
                if value not in values:
                    raise ValueError(
                        f"{self.skill}: parameter {path!r} expects {_TYPE_NAMES[kind]}, and "
                        f"{value} is outside {scalars.bounds(values)}"
                    )
                return value
        elif kind in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT):
            if isinstance(value, int | float) and not isinstance(value, bool):
                return float(value)
        elif kind == FieldDescriptor.TYPE_STRING:
            if isinstance(value, str):
                return value
        elif kind == FieldDescriptor.TYPE_BYTES:
            if isinstance(value, bytes | bytearray):
                return bytes(value)
        elif kind == FieldDescriptor.TYPE_ENUM:
            return self.enum(_enum_of(field), value, path)
        raise self._type_error(path, single_type_name(field), value)

    def enum(self, enum: EnumDescriptor, value: object, path: str) -> int:
        if isinstance(value, str) and value in enum.values_by_name:
            return int(enum.values_by_name[value].number)
        if (
            isinstance(value, int)
            and not isinstance(value, bool)
            and value in enum.values_by_number
        ):
            return value
        raise ValueError(
            f"{self.skill}: parameter {path!r} expects enum {enum.full_name} "
            f"({_enum_names(enum)}), got {_got(value)}"
        )


def _zero(field: FieldDescriptor) -> object:
    """The zero value of a scalar field's element, as a placeholder for an assignment."""
    kind = field.type
    if kind == FieldDescriptor.TYPE_BOOL:
        return False
    if kind in (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT):
        return 0.0
    if kind == FieldDescriptor.TYPE_STRING:
        return ""
    if kind == FieldDescriptor.TYPE_BYTES:
        return b""
    if kind == FieldDescriptor.TYPE_ENUM:
        return _enum_of(field).values[0].number
    return 0


def _is_seconds(value: object) -> bool:
    return isinstance(value, timedelta) or (
        isinstance(value, int | float) and not isinstance(value, bool)
    )


def _set_value(target: struct_pb2.Value, value: object) -> None:
    """A google.protobuf.Value from plain Python data (JSON-like). The caller's message may
    come from another pool than struct_pb2's (a skill's types): same fields, same methods."""
    if value is None:
        target.null_value = struct_pb2.NULL_VALUE
    elif isinstance(value, bool):
        target.bool_value = value
    elif isinstance(value, int | float):
        target.number_value = float(value)
    elif isinstance(value, str):
        target.string_value = value
    elif isinstance(value, Mapping):
        target.struct_value.update(value)
    elif isinstance(value, list | tuple):
        target.list_value.extend(value)
    else:
        raise TypeError(f"{type(value).__name__} is not JSON-like data")


def _compatible(expected: Shape, actual: Shape) -> bool:
    """False only for a clear mismatch; anything unknown is left to the executive."""
    if "dynamic" in (expected.kind, actual.kind):
        return True
    if expected.kind == "scalar" and actual.kind == "scalar":
        if expected.cel_type in _NUMERIC and actual.cel_type in _NUMERIC:
            return True
        return expected.cel_type == actual.cel_type
    if expected.kind == "message" and actual.kind == "message":
        assert expected.descriptor is not None and actual.descriptor is not None
        return bool(expected.descriptor.full_name == actual.descriptor.full_name)
    if expected.kind == "list" and actual.kind == "list":
        return _compatible(expected.element or Shape("dynamic"), actual.element or Shape("dynamic"))
    return expected.kind == "map" and actual.kind in ("map", "message")


def fill_parameters(skill: str, message: Message, values: Mapping[str, object]) -> dict[str, str]:
    """Write values into message; returns the assignments (parameter path -> CEL text)."""
    filler = _Filler(skill)
    filler.fields(message, values, "")
    return filler.assignments

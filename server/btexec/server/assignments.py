"""Task parameter assignments: write CEL results at a path into a parameter message.

Path grammar (DESIGN §3): ``a``, ``a.b.c``, ``a[3]``, ``a[3].b``, and ``a[*]`` (append, only as
the last element). :func:`parse_path` checks the syntax, :func:`check_path` checks a path
against the parameter message's descriptor when the tree is created (so a typo is a creation
error, not a run-time one), and :func:`assign` converts a celpy value to the field's type
when the Task starts. Conversions are strict where a silent change would surprise: int ->
double is fine, double -> int only for whole numbers, bool only from bool, string only from
string.
"""

from __future__ import annotations

import datetime
import math
import re
from dataclasses import dataclass
from typing import Any, cast

from btexec.server.cel_values import (
    WRAPPER_TYPES,
    MessageValue,
    cel_to_any,
    cel_type_name,
    enum_type_of,
    fill_value,
    format_duration,
    format_timestamp,
    is_integral,
    is_map_field,
    message_type_of,
)
from btexec.v1 import scalars
from celpy import celtypes
from google.protobuf import any_pb2, duration_pb2, message_factory, struct_pb2, timestamp_pb2
from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.message import Message

__all__ = [
    "AssignmentError",
    "ParameterPath",
    "PathError",
    "PathSegment",
    "assign",
    "check_path",
    "message_from_cel",
    "parse_path",
]


class PathError(ValueError):
    """A parameter path with bad syntax, or one that does not fit the parameter message."""


class AssignmentError(ValueError):
    """A value that does not fit the field it is assigned to (found when the Task starts)."""


@dataclass(frozen=True)
class PathSegment:
    """One field of a path: ``name``, ``name[index]`` or ``name[*]`` (append)."""

    name: str
    index: int | None = None
    append: bool = False

    def __str__(self) -> str:
        if self.append:
            return f"{self.name}[*]"
        if self.index is not None:
            return f"{self.name}[{self.index}]"
        return self.name


@dataclass(frozen=True)
class ParameterPath:
    """A parsed parameter path; ``text`` is the path as written."""

    text: str
    segments: tuple[PathSegment, ...]

    def __str__(self) -> str:
        return self.text


_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")
_INDEX = re.compile(r"\[(?:([0-9]+)|(\*))\]")


def parse_path(path: str) -> ParameterPath:
    """Parses ``path``; raises :class:`PathError` naming the position of a syntax error."""
    if not isinstance(path, str) or not path:
        raise PathError("parameter path is empty")
    segments: list[PathSegment] = []
    pos = 0
    while True:
        name = _NAME.match(path, pos)
        if name is None:
            raise PathError(f"parameter path {path!r}: expected a field name at position {pos + 1}")
        pos = name.end()
        index: int | None = None
        append = False
        if pos < len(path) and path[pos] == "[":
            bracket = _INDEX.match(path, pos)
            if bracket is None:
                raise PathError(
                    f"parameter path {path!r}: expected [number] or [*] at position {pos + 1}"
                )
            if bracket.group(2):
                append = True
            else:
                index = int(bracket.group(1))
            pos = bracket.end()
        segments.append(PathSegment(name.group(), index, append))
        if pos == len(path):
            break
        if path[pos] == "[":
            raise PathError(f"parameter path {path!r}: only one index per field is allowed")
        if path[pos] != ".":
            raise PathError(
                f"parameter path {path!r}: unexpected {path[pos]!r} at position {pos + 1}"
            )
        if append:
            raise PathError(f"parameter path {path!r}: [*] (append) is allowed only at the end")
        pos += 1
    return ParameterPath(path, tuple(segments))


def _field_type_name(field: FieldDescriptor) -> str:
    if field.type == FieldDescriptor.TYPE_ENUM:
        return str(enum_type_of(field).full_name)
    if field.type in (FieldDescriptor.TYPE_MESSAGE, FieldDescriptor.TYPE_GROUP):
        return str(message_type_of(field).full_name)
    return _SCALAR_NAMES[field.type]


_F = FieldDescriptor
_SCALAR_NAMES = {
    _F.TYPE_DOUBLE: "double",
    _F.TYPE_FLOAT: "float",
    _F.TYPE_INT64: "int64",
    _F.TYPE_UINT64: "uint64",
    _F.TYPE_INT32: "int32",
    _F.TYPE_FIXED64: "fixed64",
    _F.TYPE_FIXED32: "fixed32",
    _F.TYPE_BOOL: "bool",
    _F.TYPE_STRING: "string",
    _F.TYPE_BYTES: "bytes",
    _F.TYPE_UINT32: "uint32",
    _F.TYPE_SFIXED32: "sfixed32",
    _F.TYPE_SFIXED64: "sfixed64",
    _F.TYPE_SINT32: "sint32",
    _F.TYPE_SINT64: "sint64",
}
_FLOAT_MAX = 3.4028234663852886e38


def _is_message(field: FieldDescriptor) -> bool:
    return field.type in (_F.TYPE_MESSAGE, _F.TYPE_GROUP)


def _walk(descriptor: Descriptor, path: ParameterPath) -> list[FieldDescriptor]:
    """The field of every segment; raises PathError where the path does not fit."""
    fields: list[FieldDescriptor] = []
    current = descriptor
    last = len(path.segments) - 1
    for i, segment in enumerate(path.segments):
        where = f"parameter path {path.text!r}"
        field = current.fields_by_name.get(segment.name)
        if field is None:
            raise PathError(f"{where}: {current.name} has no field {segment.name!r}")
        label = f"{current.name}.{segment.name}"
        if is_map_field(field):
            raise PathError(f"{where}: {label} is a map field; maps cannot be assigned into")
        indexed = segment.index is not None or segment.append
        if indexed and not field.is_repeated:
            raise PathError(f"{where}: {label} is not repeated, so it cannot be indexed")
        if i < last:
            if field.is_repeated and not indexed:
                raise PathError(f"{where}: {label} is repeated; select an element with [i]")
            if not _is_message(field):
                raise PathError(
                    f"{where}: {label} is a {_field_type_name(field)}, it has no fields"
                )
            current = message_type_of(field)
        fields.append(field)
    return fields


def check_path(descriptor: Descriptor, path: ParameterPath) -> None:
    """Checks ``path`` against the parameter message type; raises :class:`PathError`.

    Every field must exist, ``[i]``/``[*]`` only on repeated fields, fields along the way must
    be messages (a repeated one indexed), and no map fields.
    """
    _walk(descriptor, path)


def assign(message: Message, path: ParameterPath, value: Any) -> None:
    """Writes celpy ``value`` at ``path`` in ``message`` (in place), converting it to the field.

    Raises :class:`AssignmentError` for a value that does not fit (type, range, an index past
    the end) and :class:`PathError` for a path that does not fit the message.
    """
    fields = _walk(cast(Descriptor, message.DESCRIPTOR), path)
    current = message
    for segment, field in zip(path.segments[:-1], fields[:-1], strict=True):
        if segment.index is not None:
            container = getattr(current, field.name)
            _check_index(path, segment, len(container))
            current = container[segment.index]
        else:
            current = getattr(current, field.name)
    segment, field = path.segments[-1], fields[-1]
    where = path.text
    if segment.append:
        container = getattr(current, field.name)
        if _is_message(field):
            container.add().CopyFrom(message_from_cel(message_type_of(field), value, where))
        else:
            container.append(_scalar(field, value, where))
    elif segment.index is not None:
        container = getattr(current, field.name)
        _check_index(path, segment, len(container))
        if _is_message(field):
            item = message_from_cel(message_type_of(field), value, where)
            container[segment.index].CopyFrom(item)
        else:
            container[segment.index] = _scalar(field, value, where)
    else:
        _set_field(current, field, value, where)


def _check_index(path: ParameterPath, segment: PathSegment, size: int) -> None:
    assert segment.index is not None
    if segment.index >= size:
        raise AssignmentError(
            f"parameter {path.text!r}: index {segment.index} is past the end of "
            f"{segment.name!r} ({size} element{'' if size == 1 else 's'})"
        )


def _describe(value: Any) -> str:
    """'string \\'abc\\'', 'double 1.5', 'list' ... for error messages."""
    kind = cel_type_name(value)
    text: str | None = None
    if value is None:
        return "null"
    if isinstance(value, bool | celtypes.BoolType):
        text = "true" if value else "false"
    elif isinstance(value, int):
        text = str(int(value))
    elif isinstance(value, float):
        text = repr(float(value))
    elif isinstance(value, str):
        shown = str(value) if len(value) <= 40 else str(value)[:37] + "..."
        text = repr(shown)
    elif isinstance(value, bytes):
        text = repr(bytes(value[:20])) + ("..." if len(value) > 20 else "")
    elif isinstance(value, datetime.datetime):
        text = format_timestamp(value)
    elif isinstance(value, datetime.timedelta):
        text = format_duration(value)
    return f"{kind} {text}" if text is not None else kind


def _mismatch(where: str, expected: str, value: Any, why: str = "") -> AssignmentError:
    suffix = f" ({why})" if why else ""
    return AssignmentError(
        f"parameter {where!r} expects {expected}, got {_describe(value)}{suffix}"
    )


def _scalar(field: FieldDescriptor, value: Any, where: str) -> Any:
    """Converts a celpy scalar to the Python value of a non-message field."""
    kind = field.type
    expected = _field_type_name(field)
    is_bool = isinstance(value, bool | celtypes.BoolType)
    if kind in (_F.TYPE_DOUBLE, _F.TYPE_FLOAT):
        if is_bool or not isinstance(value, int | float):
            raise _mismatch(where, expected, value)
        number = float(value)
        if kind == _F.TYPE_FLOAT and math.isfinite(number) and abs(number) > _FLOAT_MAX:
            raise _mismatch(where, expected, value, "out of range")
        return number
    if kind in scalars.INTEGERS:
        if is_bool or not isinstance(value, int | float):
            raise _mismatch(where, expected, value)
        if isinstance(value, float) and not is_integral(value):
            raise _mismatch(where, expected, value, "not a whole number")
        integer = int(value)
        if integer not in scalars.INTEGERS[kind]:
            raise _mismatch(where, expected, value, "out of range")
        return integer
    if kind == _F.TYPE_BOOL:
        if not is_bool:
            raise _mismatch(where, expected, value)
        return bool(value)
    if kind == _F.TYPE_STRING:
        if not isinstance(value, str):
            raise _mismatch(where, expected, value)
        return str(value)
    if kind == _F.TYPE_BYTES:
        if not isinstance(value, bytes):
            raise _mismatch(where, expected, value)
        return bytes(value)
    if kind == _F.TYPE_ENUM:
        enum = enum_type_of(field)
        if isinstance(value, str):
            named = enum.values_by_name.get(str(value))
            if named is None:
                raise _mismatch(where, expected, value, f"{enum.name} has no such value")
            return named.number
        if is_bool or not isinstance(value, int):
            raise _mismatch(where, expected, value)
        number = int(value)
        if number not in scalars.ENUM:
            raise _mismatch(where, expected, value, "out of range")
        if enum.is_closed and number not in enum.values_by_number:
            raise _mismatch(where, expected, value, f"{enum.name} has no such value")
        return number
    raise _mismatch(where, expected, value)  # pragma: no cover - every scalar kind handled


def _set_field(message: Message, field: FieldDescriptor, value: Any, where: str) -> None:
    name = field.name
    if is_map_field(field):
        if not isinstance(value, dict) or isinstance(value, MessageValue):
            raise _mismatch(where, f"map of {_map_value_name(field)}", value)
        key_field = message_type_of(field).fields_by_name["key"]
        value_field = message_type_of(field).fields_by_name["value"]
        target = getattr(message, name)
        target.clear()
        for key, item in value.items():
            item_where = f"{where}[{_describe(key).split(' ', 1)[-1]}]"
            converted_key = _scalar(key_field, key, item_where)
            if _is_message(value_field):
                built = message_from_cel(message_type_of(value_field), item, item_where)
                target[converted_key].CopyFrom(built)
            else:
                target[converted_key] = _scalar(value_field, item, item_where)
        return
    if field.is_repeated:
        if not isinstance(value, list):
            raise _mismatch(where, f"list of {_field_type_name(field)}", value)
        container = getattr(message, name)
        del container[:]
        for i, item in enumerate(value):
            item_where = f"{where}[{i}]"
            if _is_message(field):
                container.add().CopyFrom(message_from_cel(message_type_of(field), item, item_where))
            else:
                container.append(_scalar(field, item, item_where))
        return
    if _is_message(field):
        if value is None and message_type_of(field).full_name != "google.protobuf.Value":
            message.ClearField(name)  # null: leave the (wrapper) field unset
            return
        getattr(message, name).CopyFrom(message_from_cel(message_type_of(field), value, where))
        return
    setattr(message, name, _scalar(field, value, where))


def _map_value_name(field: FieldDescriptor) -> str:
    return _field_type_name(message_type_of(field).fields_by_name["value"])


def message_from_cel(descriptor: Descriptor, value: Any, where: str) -> Message:
    """Builds a message of type ``descriptor`` from a celpy value.

    Accepts a converted message of the same type, a CEL map with field names as keys, and for
    the well-known types their CEL form (a wrapper's primitive, timestamp, duration, a JSON-like
    value for Struct/Value/ListValue, any message or primitive for Any).
    """
    message = message_factory.GetMessageClass(descriptor)()
    full_name = descriptor.full_name
    expected = str(full_name)
    if full_name in WRAPPER_TYPES:
        value_field = descriptor.fields_by_name["value"]
        # one of nine wrapper classes, whose value field's type _scalar() checked
        message.value = _scalar(value_field, value, where)  # type: ignore[attr-defined]  # a wrapper
        return message
    if full_name == "google.protobuf.Timestamp":
        if not isinstance(value, datetime.datetime):
            raise _mismatch(where, "timestamp", value)
        cast(timestamp_pb2.Timestamp, message).FromDatetime(value)  # maybe another pool's
        return message
    if full_name == "google.protobuf.Duration":
        if not isinstance(value, datetime.timedelta):
            raise _mismatch(where, "duration", value)
        cast(duration_pb2.Duration, message).FromTimedelta(value)
        return message
    if full_name in (
        "google.protobuf.Value",
        "google.protobuf.Struct",
        "google.protobuf.ListValue",
    ):
        return _json_message(message, value, where)
    if full_name == "google.protobuf.Any":
        packed = any_pb2.Any()
        if isinstance(value, MessageValue):
            packed.Pack(message_from_cel(value.descriptor, value, where))
        else:
            try:
                packed = cel_to_any(value)
            except ValueError:
                raise _mismatch(where, expected, value) from None
        message.CopyFrom(packed)
        return message
    if isinstance(value, MessageValue):
        if value.descriptor.full_name != full_name:
            raise _mismatch(where, expected, value)
    elif not isinstance(value, dict):
        raise _mismatch(where, expected, value)
    for key, item in value.items():
        if not isinstance(key, str):
            raise AssignmentError(
                f"parameter {where!r}: {descriptor.name} field names are strings, "
                f"got {_describe(key)}"
            )
        field = descriptor.fields_by_name.get(str(key))
        if field is None:
            raise AssignmentError(
                f"parameter {where!r}: {descriptor.name} has no field {str(key)!r}"
            )
        _set_field(message, field, item, f"{where}.{key}")
    return message


def _json_message(message: Message, value: Any, where: str) -> Message:
    full_name = message.DESCRIPTOR.full_name
    holder = struct_pb2.Value()
    try:
        fill_value(holder, value)
    except ValueError:
        raise _mismatch(where, "a JSON-like value", value) from None
    if full_name == "google.protobuf.Value":
        message.CopyFrom(holder)
    elif full_name == "google.protobuf.Struct":
        if holder.WhichOneof("kind") != "struct_value":
            raise _mismatch(where, "map", value)
        message.CopyFrom(holder.struct_value)
    else:
        if holder.WhichOneof("kind") != "list_value":
            raise _mismatch(where, "list", value)
        message.CopyFrom(holder.list_value)
    return message

"""Message literals: a CEL ``pkg.Msg{field: value}`` built into the real protobuf message.

The message is built with protobuf itself, so field types, ranges, proto2/proto3 presence and
defaults are protobuf's, then converted with ``cel_values.message_to_cel``: a well-known type
becomes its CEL value (``google.protobuf.Int64Value{value: 1}`` is ``1``,
``google.protobuf.ListValue{...}`` a list). Field values are typed as CEL types them: an int
field takes an int, a uint field a uint, a double field a double (no silent conversion), an
enum field an int in the int32 range. A null leaves a message field unset and drops a list or
map element, except where null is a value (Value, Any). Times keep their nanoseconds.
``pkg.Enum(2)`` and ``pkg.Enum('NAME')`` convert to an enum constant's int (:func:`enum_value`).

The names (which message type, which enum) are resolved at compile time by ``types.py``.
"""

from __future__ import annotations

import datetime
from typing import Any, cast

from btexec.server.assignments import AssignmentError, message_from_cel
from btexec.server.cel_values import (
    WRAPPER_TYPES,
    ConversionError,
    MessageValue,
    OpaqueAny,
    cel_to_any,
    cel_type_name,
    enum_type_of,
    is_map_field,
    message_to_cel,
    message_type_of,
)
from btexec.v1 import scalars
from celpy import celtypes
from google.protobuf import (
    any_pb2,
    duration_pb2,
    json_format,
    message_factory,
    struct_pb2,
    timestamp_pb2,
)
from google.protobuf.descriptor import Descriptor, EnumDescriptor, FieldDescriptor
from google.protobuf.message import Message

_F = FieldDescriptor

_INT_KINDS = {**scalars.SIGNED, _F.TYPE_ENUM: scalars.ENUM}  # CEL int (an enum is one too)


class BuildError(ValueError):
    """A message literal that does not fit its type (unknown field, wrong type, out of range)."""


def enum_value(enum: EnumDescriptor, value: Any) -> Any:
    """``pkg.Enum(2)`` or ``pkg.Enum('NAME')``: the constant's int; raises :class:`BuildError`."""
    if isinstance(value, str):
        named = enum.values_by_name.get(str(value))
        if named is None:
            raise BuildError(f"{enum.full_name} has no value named {str(value)!r}")
        return celtypes.IntType(named.number)
    if isinstance(value, int) and not isinstance(value, celtypes.BoolType | bool):
        if int(value) not in scalars.ENUM:
            raise BuildError(f"{enum.full_name}({int(value)}): out of range for an enum")
        return celtypes.IntType(int(value))
    raise BuildError(f"no such overload: {enum.full_name}({cel_type_name(value)})")


def build(descriptor: Descriptor, fields: dict[str, Any]) -> Any:
    """The CEL value of the message literal ``descriptor{fields}``; raises :class:`BuildError`."""
    message = message_factory.GetMessageClass(descriptor)()
    for name, value in fields.items():
        field = descriptor.fields_by_name.get(str(name))
        if field is None:
            raise BuildError(f"no such field {str(name)!r} on {descriptor.full_name}")
        try:
            _set(message, field, value)
        except (AssignmentError, ConversionError, TypeError, ValueError, OverflowError) as ex:
            if isinstance(ex, BuildError):
                raise
            raise BuildError(f"field {field.full_name}: {str(ex)[:160]}") from None
    if descriptor.full_name == "google.protobuf.Any" and not getattr(message, "type_url", ""):
        raise BuildError("a google.protobuf.Any literal needs a type_url")
    return message_to_cel(message)


def _where(field: FieldDescriptor) -> str:
    return str(field.full_name)


def _mismatch(field: FieldDescriptor, wanted: str, value: Any) -> BuildError:
    return BuildError(f"field {_where(field)} is {wanted}, not {cel_type_name(value)}")


def _scalar(field: FieldDescriptor, value: Any) -> Any:
    """A CEL scalar as the Python value of a scalar field, typed strictly as CEL types it."""
    kind = field.type
    is_bool = isinstance(value, celtypes.BoolType | bool)
    if kind in _INT_KINDS:
        if is_bool or isinstance(value, celtypes.UintType) or not isinstance(value, int):
            raise _mismatch(field, "int", value)
        if int(value) not in _INT_KINDS[kind]:
            raise BuildError(f"field {_where(field)}: {int(value)} is out of range")
        return int(value)
    if kind in scalars.UNSIGNED:
        if not isinstance(value, celtypes.UintType):
            raise _mismatch(field, "uint", value)
        if int(value) not in scalars.UNSIGNED[kind]:
            raise BuildError(f"field {_where(field)}: {int(value)} is out of range")
        return int(value)
    if kind in (_F.TYPE_DOUBLE, _F.TYPE_FLOAT):
        if not isinstance(value, float):
            raise _mismatch(field, "double", value)
        return float(value)  # a float field rounds (past its range: infinity), as protobuf
    if kind == _F.TYPE_BOOL:
        if not is_bool:
            raise _mismatch(field, "bool", value)
        return bool(value)
    if kind == _F.TYPE_STRING:
        if not isinstance(value, str):
            raise _mismatch(field, "string", value)
        return str(value)
    if kind == _F.TYPE_BYTES:
        if not isinstance(value, bytes):
            raise _mismatch(field, "bytes", value)
        return bytes(value)
    raise _mismatch(field, "a scalar", value)  # pragma: no cover - message kinds go elsewhere


def _is_message(field: FieldDescriptor) -> bool:
    return field.type in (_F.TYPE_MESSAGE, _F.TYPE_GROUP)


def _sub_message(field: FieldDescriptor, descriptor: Descriptor, value: Any) -> Message:
    """The protobuf message a CEL value makes in a message field of type ``descriptor``."""
    full_name = descriptor.full_name
    if full_name in WRAPPER_TYPES:  # CEL typing of the primitive (message_from_cel is lenient)
        wrapper = message_factory.GetMessageClass(descriptor)()
        wrapper.value = _scalar(descriptor.fields_by_name["value"], value)  # type: ignore[attr-defined]  # any of the wrappers
        return wrapper
    if full_name in _TIME_TYPES and isinstance(value, _TIME_TYPES[full_name]):
        # to the nanosecond (message_from_cel keeps microseconds)
        return cel_to_any_message(cast(datetime.datetime | datetime.timedelta, value))
    if full_name == "google.protobuf.Any" and isinstance(value, OpaqueAny):
        return any_pb2.Any(value=value.data)
    if full_name == "google.protobuf.Any" and isinstance(value, MessageValue):
        packed = any_pb2.Any()
        packed.Pack(_rebuild(value))
        return packed
    if full_name == "google.protobuf.Value" and isinstance(value, MessageValue):
        # A message in a JSON value: protobuf's JSON mapping (a FieldMask is "a,b").
        inner = json_format.MessageToDict(_rebuild(value))
        return json_format.ParseDict(inner, struct_pb2.Value())
    if isinstance(value, MessageValue):
        if value.type_name != full_name:
            raise _mismatch(field, full_name, value)
        return _rebuild(value)
    if full_name == "google.protobuf.Struct":
        if not isinstance(value, dict):
            raise _mismatch(field, "a map", value)
        if not all(isinstance(key, str) for key in value):
            raise BuildError(f"field {_where(field)}: a Struct's keys must be strings")
    elif not full_name.startswith("google.protobuf."):
        raise _mismatch(field, full_name, value)
    # Any (of a primitive), Value, ListValue, Struct, Timestamp, Duration from their CEL form.
    return message_from_cel(descriptor, value, _where(field))


_TIME_TYPES: dict[str, type] = {
    "google.protobuf.Timestamp": datetime.datetime,
    "google.protobuf.Duration": datetime.timedelta,
}


def cel_to_any_message(value: datetime.datetime | datetime.timedelta) -> Message:
    """The Timestamp or Duration message of a CEL time, to the nanosecond."""
    packed = cel_to_any(value)
    message: Message = (
        timestamp_pb2.Timestamp()
        if isinstance(value, datetime.datetime)
        else duration_pb2.Duration()
    )
    packed.Unpack(message)
    return message


def _rebuild(value: MessageValue) -> Message:
    """The protobuf message of a converted message (its present fields, typed as they are)."""
    descriptor = value.descriptor
    message = message_factory.GetMessageClass(descriptor)()
    for name, item in value.items():
        field = descriptor.fields_by_name.get(str(name))
        if field is None:  # an extension (msg.`pkg.ext`)
            raise BuildError(
                f"{descriptor.full_name}: a message with extension {str(name)!r} cannot be"
                " put into another message"
            )
        _set(message, field, item)
    return message


def _set(message: Message, field: FieldDescriptor, value: Any) -> None:
    name = field.name
    if is_map_field(field):
        if not isinstance(value, dict) or isinstance(value, MessageValue):
            raise _mismatch(field, "a map", value)
        entry = message_type_of(field)
        key_field, value_field = entry.fields_by_name["key"], entry.fields_by_name["value"]
        target = getattr(message, name)
        for key, item in value.items():
            converted = _scalar(key_field, key)
            if item is None and _is_message(value_field) and _null(value_field):
                continue
            if _is_message(value_field):
                target[converted].CopyFrom(
                    _sub_message(value_field, message_type_of(value_field), item)
                )
            else:
                target[converted] = _element(value_field, item)
        return
    if field.is_repeated:
        if not isinstance(value, list):
            raise _mismatch(field, "a list", value)
        container = getattr(message, name)
        for item in value:
            if item is None and _is_message(field) and _null(field):
                continue
            if _is_message(field):
                container.add().CopyFrom(_sub_message(field, message_type_of(field), item))
            else:
                container.append(_element(field, item))
        return
    if _is_message(field):
        descriptor = message_type_of(field)
        if value is None and _null(field):
            return  # null: the field stays unset
        getattr(message, name).CopyFrom(_sub_message(field, descriptor, value))
        return
    setattr(message, name, _element(field, value))


_NULL_IS_A_VALUE = frozenset({"google.protobuf.Value", "google.protobuf.Any"})
_NEVER_NULL = frozenset({"google.protobuf.Struct", "google.protobuf.ListValue"})


def _null(field: FieldDescriptor) -> bool:
    """Whether a null for message ``field`` is left out (unset); raises where it cannot be.

    CEL: null unsets a message field and drops a list or map element, except that a Value or
    Any holds it (as the JSON null) and a Struct or ListValue cannot be null.
    """
    full_name = message_type_of(field).full_name
    if full_name in _NEVER_NULL:
        raise BuildError(f"field {_where(field)}: a {full_name} cannot be null")
    return full_name not in _NULL_IS_A_VALUE


def _element(field: FieldDescriptor, value: Any) -> Any:
    if field.type == _F.TYPE_ENUM:
        number = _scalar(field, value)
        enum = enum_type_of(field)
        if enum.is_closed and number not in enum.values_by_number:
            raise BuildError(f"field {_where(field)}: {enum.full_name} has no value {number}")
        return number
    return _scalar(field, value)

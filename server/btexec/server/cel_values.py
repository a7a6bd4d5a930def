"""Protobuf values <-> celpy values, driven by message descriptors.

celpy knows nothing of protobuf, and ``json_format.MessageToDict`` breaks ordinary conditions
(int64 as strings, enums as names, camelCase names, defaults dropped). This module converts
from the descriptor instead, at most once per blackboard write:

* field names stay snake_case; int32/int64/sint/sfixed -> int, uint/fixed -> uint,
  float/double -> double, enums -> int, bytes -> bytes, repeated -> list, map -> map;
* wrappers (``google.protobuf.*Value``) -> their primitive (an unset wrapper field is null),
  Timestamp/Duration -> timestamp/duration (microsecond precision: celpy's limit),
  Struct/Value/ListValue -> JSON-like values, Any -> unpacked through ``resolve_any``;
* a top-level wrapper message becomes the plain primitive, so ``counter < 3`` works.

A converted message is a :class:`MessageValue` holding only the fields that are *present*
(set message/optional/oneof fields, non-empty repeated fields, non-default proto3 scalars).
The CEL engine (the ``cel`` package) returns the declared default for an absent field, and answers
``has(m.f)`` from presence, so both reading defaults and ``has()`` follow CEL's rules.

Conversion pauses every :data:`PACE_EVERY` elements (``pacing.pause``): in a slice, a
multi-megabyte value converts without holding the event loop.

The reverse direction: :func:`cel_to_value` (a ``google.protobuf.Value``, for the Evaluate RPC),
:func:`cel_to_any` (for Data nodes) and :func:`cel_type_name` (for error messages).
"""

from __future__ import annotations

import base64
import datetime
import math
from collections.abc import Callable
from functools import partial
from typing import Any, cast

from celpy import celtypes
from google.protobuf import (
    any_pb2,
    descriptor_pool,
    duration_pb2,
    message_factory,
    struct_pb2,
    timestamp_pb2,
    wrappers_pb2,
)
from google.protobuf.descriptor import Descriptor, EnumDescriptor, FieldDescriptor
from google.protobuf.message import DecodeError, Message

__all__ = [
    "WRAPPER_TYPES",
    "ConversionError",
    "MessageTypeValue",
    "MessageValue",
    "OpaqueAny",
    "cel_to_any",
    "cel_to_value",
    "cel_type_name",
    "merge_in_pieces",
    "message_to_cel",
    "message_type_value",
    "parse_paced",
    "unpack_paced",
]

ResolveAny = Callable[[any_pb2.Any], Message]

_UTC = datetime.UTC
EPOCH = datetime.datetime(1970, 1, 1, tzinfo=_UTC)
_MAX_EXACT_DOUBLE_INT = 2**53


class ConversionError(ValueError):
    """A value that cannot be converted (an Any of an unknown type, a value CEL cannot hold)."""


class MessageValue(celtypes.MessageType):
    """A protobuf message as CEL sees it: a map of its present fields plus its descriptor."""

    def __init__(self, descriptor: Descriptor, fields: dict[celtypes.StringType, Any]) -> None:
        dict.__init__(self, fields)  # type: ignore[misc]  # celpy's MessageType is a dict
        self.descriptor = descriptor

    @property
    def type_name(self) -> str:
        return str(self.descriptor.full_name)

    def __repr__(self) -> str:
        return f"MessageValue({self.type_name}, {dict.__repr__(self)})"


class OpaqueAny(celtypes.MessageType):
    """A ``google.protobuf.Any`` that names no type: nothing to unpack it into.

    CEL compares such an Any by its serialized bytes (cel-spec's "bytewise fallback"); it
    reads as a map holding ``value`` (the bytes) and is written back as the same Any.
    """

    def __init__(self, data: bytes) -> None:
        dict.__init__(self, {_string("value"): _bytes(data)})
        self.data = data

    def __repr__(self) -> str:
        return f"OpaqueAny({self.data!r})"


class MessageTypeValue:
    """Base of the type values of message types (``type(m)``, ``pkg.Pose`` as a value).

    Each message type gets one subclass (:func:`message_type_value`), named by its full name:
    CEL type values are classes in celpy (``celtypes.IntType`` is ``int``), and two type values
    are equal only when they are the same class.
    """

    descriptor: Descriptor


_TYPE_VALUES: dict[str, type[MessageTypeValue]] = {}


def message_type_value(descriptor: Descriptor) -> type[MessageTypeValue]:
    """The CEL type value of the message type ``descriptor`` (one class per full name)."""
    full_name = str(descriptor.full_name)
    found = _TYPE_VALUES.get(full_name)
    if found is None:
        found = type(full_name, (MessageTypeValue,), {"descriptor": descriptor})
        _TYPE_VALUES[full_name] = found
    return found


# --------------------------------------------------------------------------- proto -> CEL

_int = partial(int.__new__, celtypes.IntType)
_uint = partial(int.__new__, celtypes.UintType)
_bool = partial(int.__new__, celtypes.BoolType)
_double = partial(float.__new__, celtypes.DoubleType)
_string = partial(str.__new__, celtypes.StringType)
_bytes = partial(bytes.__new__, celtypes.BytesType)

_T = FieldDescriptor
_SCALAR: dict[int, Callable[[Any], Any]] = {
    _T.TYPE_DOUBLE: _double,
    _T.TYPE_FLOAT: _double,
    _T.TYPE_INT32: _int,
    _T.TYPE_INT64: _int,
    _T.TYPE_SINT32: _int,
    _T.TYPE_SINT64: _int,
    _T.TYPE_SFIXED32: _int,
    _T.TYPE_SFIXED64: _int,
    _T.TYPE_UINT32: _uint,
    _T.TYPE_UINT64: _uint,
    _T.TYPE_FIXED32: _uint,
    _T.TYPE_FIXED64: _uint,
    _T.TYPE_BOOL: _bool,
    _T.TYPE_STRING: _string,
    _T.TYPE_BYTES: _bytes,
    _T.TYPE_ENUM: _int,
}

_WRAPPERS: dict[str, Callable[[Any], Any]] = {
    "google.protobuf.DoubleValue": _double,
    "google.protobuf.FloatValue": _double,
    "google.protobuf.Int32Value": _int,
    "google.protobuf.Int64Value": _int,
    "google.protobuf.UInt32Value": _uint,
    "google.protobuf.UInt64Value": _uint,
    "google.protobuf.BoolValue": _bool,
    "google.protobuf.StringValue": _string,
    "google.protobuf.BytesValue": _bytes,
}

WRAPPER_TYPES = frozenset(_WRAPPERS)
"""The nine ``google.protobuf.*Value`` wrappers: each a message holding one primitive
``value``, which CEL reads as that primitive (an unset wrapper field as null)."""

# Per descriptor: field number -> (CEL name, converter(value, resolve_any)).
_FieldPlan = tuple[celtypes.StringType, Callable[[Any, ResolveAny | None], Any]]
_PLANS: dict[Descriptor, dict[int, _FieldPlan]] = {}
_DEFAULTS: dict[Descriptor, dict[str, Any]] = {}


def message_to_cel(msg: Message, resolve_any: ResolveAny | None = None) -> Any:
    """Converts ``msg`` (any message, well-known types included) to a celpy value.

    ``resolve_any`` unpacks a ``google.protobuf.Any`` into a message; without it the type is
    looked up in the default descriptor pool. Raises :class:`ConversionError` for an Any whose
    type is unknown.
    """
    return _convert_message(msg, resolve_any)


def _convert_message(msg: Message, resolve_any: ResolveAny | None) -> Any:
    descriptor = cast(Descriptor, msg.DESCRIPTOR)
    special = _SPECIAL.get(descriptor.full_name)
    if special is not None:
        return special(msg, resolve_any)
    plan = _PLANS.get(descriptor)
    if plan is None:
        plan = _plan_for(descriptor)
    fields = {}
    for field, value in msg.ListFields():
        try:
            name, convert = plan[field.number]
        except KeyError:  # an extension: CEL names it by its full name (msg.`pkg.ext`)
            name, convert = _extension_plan(field)
        fields[name] = convert(value, resolve_any)
    return MessageValue(descriptor, fields)


_EXTENSION_PLANS: dict[FieldDescriptor, _FieldPlan] = {}


def _extension_plan(field: FieldDescriptor) -> _FieldPlan:
    plan = _EXTENSION_PLANS.get(field)
    if plan is None:
        plan = _EXTENSION_PLANS[field] = (_string(field.full_name), _field_converter(field))
    return plan


def _extension(descriptor: Descriptor, name: str) -> FieldDescriptor | None:
    """The extension of ``descriptor`` whose full name is ``name``, or None."""
    if "." not in name:
        return None
    try:
        field = descriptor.file.pool.FindExtensionByName(name)
    except KeyError:
        return None
    return field if field.containing_type is descriptor else None


def _plan_for(descriptor: Descriptor) -> dict[int, _FieldPlan]:
    plan = {f.number: (_string(f.name), _field_converter(f)) for f in descriptor.fields}
    _PLANS[descriptor] = plan
    return plan


def message_type_of(field: FieldDescriptor) -> Descriptor:
    """The message type of a message field."""
    message_type = field.message_type
    if message_type is None:  # pragma: no cover - only asked of message fields
        raise ConversionError(f"field {field.full_name} is not a message field")
    return message_type


def enum_type_of(field: FieldDescriptor) -> EnumDescriptor:
    """The enum type of an enum field."""
    enum_type = field.enum_type
    if enum_type is None:  # pragma: no cover - only asked of enum fields
        raise ConversionError(f"field {field.full_name} is not an enum field")
    return enum_type


def is_map_field(field: FieldDescriptor) -> bool:
    """Whether ``field`` is a protobuf map (a repeated map-entry message)."""
    return bool(
        field.type == _T.TYPE_MESSAGE
        and field.message_type is not None
        and message_type_of(field).GetOptions().map_entry
    )


def _element_converter(field: FieldDescriptor) -> Callable[[Any, ResolveAny | None], Any]:
    if field.type == _T.TYPE_MESSAGE or field.type == _T.TYPE_GROUP:
        return _convert_message
    scalar = _SCALAR[field.type]
    return lambda value, _resolve: scalar(value)


def _field_converter(field: FieldDescriptor) -> Callable[[Any, ResolveAny | None], Any]:
    if is_map_field(field):
        key_convert = _element_converter(message_type_of(field).fields_by_name["key"])
        value_convert = _element_converter(message_type_of(field).fields_by_name["value"])

        def convert_map(value: Any, resolve: ResolveAny | None) -> celtypes.MapType:
            result = celtypes.MapType()
            for k, v in value.items():
                dict.__setitem__(result, key_convert(k, resolve), value_convert(v, resolve))
                _tick()
            return result

        return convert_map
    element = _element_converter(field)
    if field.is_repeated:
        return lambda value, resolve: _paced_list(value, lambda v: element(v, resolve))
    return element


# --------------------------------------------------------------------------- pacing
#
# A blackboard value may be megabytes (a 3.8 MB ListValue is 350,000 numbers: ~240 ms of
# conversion). Conversion pauses (``pacing.pause``) every PACE_EVERY elements, counted
# across nested containers, so in a slice (``slicing.py``) the loop runs between them;
# inline, or off the loop, a pause costs nothing. The blackboard decides where a value is
# converted (blackboard.py: a big one only in slices).

PACE_EVERY = 256
"""Elements converted between two pauses: ~0.1-0.5 ms of work."""


class _Pace:
    count = 0  # elements converted since the last pause (any thread: a race only shifts it)


def _tick(units: int = 1) -> None:
    _Pace.count += units
    if _Pace.count >= PACE_EVERY:
        _Pace.count = 0
        from btexec.server.cel.pacing import pause  # here: the cel package imports this module

        pause()


def _paced_list(values: Any, convert: Callable[[Any], Any]) -> celtypes.ListType:
    """``ListType([convert(v) for v in values])``, pausing every :data:`PACE_EVERY`."""
    count = len(values)
    if count <= PACE_EVERY:
        _tick(count)
        return celtypes.ListType([convert(v) for v in values])
    result = celtypes.ListType()
    for start in range(0, count, PACE_EVERY):
        result.extend([convert(v) for v in values[start : start + PACE_EVERY]])
        _tick(PACE_EVERY)
    return result


def _timestamp(msg: Any, _resolve: ResolveAny | None = None) -> celtypes.TimestampType:
    return timestamp_from_nanos(msg.seconds * _NANOS + msg.nanos)


def _duration(msg: Any, _resolve: ResolveAny | None = None) -> celtypes.DurationType:
    return duration_from_nanos(msg.seconds * _NANOS + msg.nanos)


# --------------------------------------------------------------------------- nanoseconds
#
# celpy's timestamps and durations are Python datetimes and timedeltas: microseconds. CEL's
# are protobuf's, nanoseconds. A time finer than a microsecond is one of these subclasses,
# carrying the 1-999 nanoseconds past celpy's microseconds; btexec's arithmetic, comparisons
# and formatting use :func:`time_nanos`, the exact count.

_NANOS = 1_000_000_000


class NanoTimestamp(celtypes.TimestampType):
    """A timestamp with nanoseconds: ``extra_nanos`` (1-999) past its microseconds."""

    extra_nanos: int = 0


class NanoDuration(celtypes.DurationType):
    """A duration with nanoseconds: ``extra_nanos`` (-999-999, the duration's sign) past its
    microseconds."""

    extra_nanos: int = 0


def time_nanos(value: datetime.datetime | datetime.timedelta) -> int:
    """A timestamp's nanoseconds since the epoch, or a duration's, exactly."""
    delta = value - EPOCH if isinstance(value, datetime.datetime) else value
    micros = (delta.days * 86_400 + delta.seconds) * 1_000_000 + delta.microseconds
    return micros * 1000 + getattr(value, "extra_nanos", 0)


def timestamp_from_nanos(total: int, zone: datetime.tzinfo | None = None) -> celtypes.TimestampType:
    """The timestamp ``total`` ns after the epoch (in ``zone``, default UTC).

    Raises OverflowError outside years 1-9999."""
    micros, extra = divmod(total, 1000)
    moment = EPOCH + datetime.timedelta(microseconds=micros)
    if zone is not None and zone is not _UTC:
        moment = moment.astimezone(zone)
    if not extra:
        return celtypes.TimestampType(moment)
    value = NanoTimestamp(moment)
    value.extra_nanos = extra
    return value


def duration_from_nanos(total: int) -> celtypes.DurationType:
    """The duration of ``total`` ns; raises ValueError outside protobuf's +-10,000 years."""
    micros = abs(total) // 1000 * (1 if total >= 0 else -1)
    extra = total - micros * 1000
    delta = datetime.timedelta(microseconds=micros)
    if not extra:
        return celtypes.DurationType(delta)
    value = NanoDuration(delta)
    value.extra_nanos = extra
    return value


def _struct(msg: Any, resolve: ResolveAny | None = None) -> celtypes.MapType:
    result = celtypes.MapType()
    for key, value in msg.fields.items():
        dict.__setitem__(result, _string(key), _value(value))
        _tick()
    return result


def _list_value(msg: Any, resolve: ResolveAny | None = None) -> celtypes.ListType:
    return _paced_list(msg.values, _value)


def _value(msg: Any, resolve: ResolveAny | None = None) -> Any:
    kind = msg.WhichOneof("kind")
    if kind == "number_value":
        return _double(msg.number_value)
    if kind == "string_value":
        return _string(msg.string_value)
    if kind == "bool_value":
        return _bool(msg.bool_value)
    if kind == "struct_value":
        return _struct(msg.struct_value)
    if kind == "list_value":
        return _list_value(msg.list_value)
    return None  # null_value or unset


def _any(msg: Any, resolve: ResolveAny | None) -> Any:
    if not msg.type_url:
        return OpaqueAny(bytes(msg.value))
    return _convert_message(unpack_any(msg, resolve), resolve)


def unpack_any(packed: any_pb2.Any, resolve: ResolveAny | None = None) -> Message:
    """Unpacks ``packed`` with ``resolve`` or, without it, from the default descriptor pool."""
    if resolve is not None:
        try:
            return resolve(packed)
        except ConversionError:
            raise
        except Exception as ex:  # a resolver's KeyError must not look like a missing key
            raise ConversionError(
                f"cannot unpack Any of type {packed.type_url!r}: {ex!s}"[:200]
            ) from None
    type_name = packed.type_url.rpartition("/")[2]
    try:
        descriptor = descriptor_pool.Default().FindMessageTypeByName(type_name)
    except KeyError:
        raise ConversionError(
            f"cannot unpack Any of type {packed.type_url!r}: the type is not known"
        ) from None
    message = message_factory.GetMessageClass(descriptor)()
    if not packed.Unpack(message):  # pragma: no cover - type checked above
        raise ConversionError(f"cannot unpack Any of type {packed.type_url!r}")
    return message


PIECE_BYTES = 64 * 1024
"""Serialized bytes parsed in one step by :func:`merge_in_pieces` (~1-3 ms with the scan)."""

PACED_PARSE_BYTES = 512 * 1024
"""Values over this are parsed in pieces when paced (:func:`unpack_paced`): a whole parse
runs ~5-10 ms a MB here, cutting costs ~5x that in CPU, so smaller ones parse whole."""


def unpack_paced(packed: any_pb2.Any, resolve: ResolveAny | None = None) -> Message:
    """:func:`unpack_any`, a value over :data:`PACED_PARSE_BYTES` parsed in pieces (pausing
    between them: in a slice, the loop runs between them)."""
    if len(packed.value) <= PACED_PARSE_BYTES:
        return unpack_any(packed, resolve)
    message = unpack_any(any_pb2.Any(type_url=packed.type_url), resolve)  # an empty one
    try:
        merge_in_pieces(message, packed.value)
    except DecodeError as ex:
        raise ConversionError(
            f"cannot unpack Any of type {packed.type_url!r}: {ex!s}"[:200]
        ) from None
    return message


def parse_paced(packed: any_pb2.Any, resolve: ResolveAny) -> Message:
    """``resolve(packed)``, parsed in pieces like :func:`unpack_paced`; raises what
    ``resolve`` raises for the type, ``DecodeError`` for bytes that are not the type."""
    if len(packed.value) <= PACED_PARSE_BYTES:
        return resolve(packed)
    message = resolve(any_pb2.Any(type_url=packed.type_url))
    merge_in_pieces(message, packed.value)
    return message


def merge_in_pieces(message: Message, data: bytes, piece: int = PIECE_BYTES) -> None:
    """``message.MergeFromString(data)`` in pieces of about ``piece`` bytes, pausing between.

    Why it is the same: a serialized message is a sequence of fields, and parsing the
    concatenation of two serializations is merging them (protobuf's encoding guarantee:
    repeated and map fields append, scalars take the last, messages merge). The pieces are
    cut at top-level field boundaries, so a 3.8 MB ListValue (350,000 fields) becomes ~60
    steps of ~0.5 ms instead of one ~30 ms parse that nothing can interrupt. A single huge
    field (a Value holding the list) stays one step; a group (proto2) ends the cutting.
    """
    from btexec.server.cel.pacing import pause  # here: the cel package imports this module

    end = len(data)
    start = pos = 0
    while pos < end:
        tag = data[pos]
        if tag < 0x80 and tag & 7 == 2 and pos + 1 < end and data[pos + 1] < 0x80:
            pos += 2 + data[pos + 1]  # the usual field: a short one, length-delimited
            if pos - start >= piece and pos <= end:
                message.MergeFromString(data[start:pos])
                start = pos
                pause()
            continue
        tag, pos = _varint(data, pos)
        wire = tag & 7
        if wire == 0:
            _, pos = _varint(data, pos)
        elif wire == 2:
            length, pos = _varint(data, pos)
            pos += length
        elif wire == 1:
            pos += 8
        elif wire == 5:
            pos += 4
        else:  # a group, or not a field at all: the rest in one step (its error, if any)
            break
        if pos - start >= piece and pos <= end:
            message.MergeFromString(data[start:pos])
            start = pos
            pause()
    if start < end:
        message.MergeFromString(data[start:])


def _varint(data: bytes, pos: int) -> tuple[int, int]:
    """The varint at ``pos`` and the position after it (past the end: a bad one)."""
    result = shift = 0
    end = len(data)
    while pos < end:
        byte = data[pos]
        pos += 1
        result |= (byte & 0x7F) << shift
        if byte < 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            break
    return result, end + 1


def _wrapper(convert: Callable[[Any], Any]) -> Callable[[Any, ResolveAny | None], Any]:
    return lambda msg, _resolve: convert(msg.value)


_SPECIAL: dict[str, Callable[[Any, ResolveAny | None], Any]] = {
    **{name: _wrapper(convert) for name, convert in _WRAPPERS.items()},
    "google.protobuf.Timestamp": _timestamp,
    "google.protobuf.Duration": _duration,
    "google.protobuf.Struct": _struct,
    "google.protobuf.Value": _value,
    "google.protobuf.ListValue": _list_value,
    "google.protobuf.Any": _any,
}


# --------------------------------------------------------------------------- defaults


def field_default(descriptor: Descriptor, name: str) -> Any:
    """The CEL value of an absent field ``name`` of ``descriptor``; KeyError if not declared."""
    cache = _DEFAULTS.get(descriptor)
    if cache is None:
        cache = _DEFAULTS[descriptor] = {}
    try:
        return cache[name]
    except KeyError:
        pass
    field = descriptor.fields_by_name.get(name) or _extension(descriptor, name)
    if field is None:
        raise KeyError(name)
    value = _default_for(field)
    if not isinstance(value, list | dict):  # lists and maps are made fresh for every read
        cache[name] = value
    return value


def has_field(descriptor: Descriptor, name: str) -> bool:
    """Whether ``descriptor`` declares a field ``name`` (an extension: by its full name)."""
    return name in descriptor.fields_by_name or _extension(descriptor, name) is not None


def _default_for(field: FieldDescriptor) -> Any:
    if is_map_field(field):
        return celtypes.MapType()
    if field.is_repeated:
        return celtypes.ListType()
    if field.type == _T.TYPE_MESSAGE or field.type == _T.TYPE_GROUP:
        full_name = message_type_of(field).full_name
        if full_name in _WRAPPERS or full_name in ("google.protobuf.Value", "google.protobuf.Any"):
            return None
        if full_name == "google.protobuf.Timestamp":
            return celtypes.TimestampType(EPOCH)
        if full_name == "google.protobuf.Duration":
            return celtypes.DurationType(datetime.timedelta(0))
        if full_name == "google.protobuf.Struct":
            return celtypes.MapType()
        if full_name == "google.protobuf.ListValue":
            return celtypes.ListType()
        return MessageValue(message_type_of(field), {})
    if field.type == _T.TYPE_ENUM:
        return _int(field.default_value)
    return _SCALAR[field.type](field.default_value)


# --------------------------------------------------------------------------- CEL -> proto


_CEL_TYPE_NAMES: tuple[tuple[type | tuple[type, ...], str], ...] = (
    ((bool, celtypes.BoolType), "bool"),  # before int: both are ints in Python
    (celtypes.UintType, "uint"),  # likewise
    (int, "int"),
    (float, "double"),
    (str, "string"),
    (bytes, "bytes"),
    (list, "list"),
    (OpaqueAny, "google.protobuf.Any"),  # before dict: a message is a celpy map
    (dict, "map"),
    (datetime.datetime, "google.protobuf.Timestamp"),
    (datetime.timedelta, "google.protobuf.Duration"),
    (type, "type"),
)
"""(Python types, CEL type name) in the order they are tried: the first that matches names
the value, so a subclass comes before its base."""


def cel_type_name(value: Any) -> str:
    """The CEL type name of a celpy value, for messages: 'int', 'map', 'btexec.v1.Node' ..."""
    if value is None:
        return "null_type"
    if isinstance(value, MessageValue):  # a message type is named by its value
        return value.type_name
    for types, name in _CEL_TYPE_NAMES:
        if isinstance(value, types):
            return name
    return type(value).__name__


def format_duration(value: datetime.timedelta) -> str:
    """A duration in protobuf JSON form: '1.5s', '-0.000001s', '0.000000001s'."""
    nanos = time_nanos(value)
    sign = "-" if nanos < 0 else ""
    seconds, rest = divmod(abs(nanos), _NANOS)
    return f"{sign}{seconds}.{rest:09d}".rstrip("0").rstrip(".") + "s"


def format_timestamp(value: datetime.datetime) -> str:
    """A timestamp in RFC 3339 UTC form, as protobuf JSON writes it (to the nanosecond)."""
    utc = value.astimezone(_UTC) if value.tzinfo is not None else value
    text = (
        f"{utc.year:04d}-{utc.month:02d}-{utc.day:02d}"
        f"T{utc.hour:02d}:{utc.minute:02d}:{utc.second:02d}"
    )
    fraction = utc.microsecond * 1000 + getattr(value, "extra_nanos", 0)
    if fraction:
        text += f".{fraction:09d}".rstrip("0")
    return text + "Z"


def cel_to_value(value: Any) -> struct_pb2.Value:
    """Converts a celpy value to a ``google.protobuf.Value`` (JSON-like).

    Integers go to ``number_value`` when a double holds them exactly (|v| <= 2**53), otherwise
    to ``string_value`` (as protobuf JSON writes int64); bytes become base64 strings,
    timestamps and durations their JSON strings, a message a struct of its present fields.
    """
    result = struct_pb2.Value()
    fill_value(result, value)
    return result


def fill_value(result: struct_pb2.Value, value: Any) -> None:
    """Sets ``result`` to the JSON-like form of celpy ``value`` (see :func:`cel_to_value`)."""
    if value is None:
        result.null_value = struct_pb2.NULL_VALUE
    elif isinstance(value, bool | celtypes.BoolType):
        result.bool_value = bool(value)
    elif isinstance(value, int):
        if abs(value) <= _MAX_EXACT_DOUBLE_INT:
            result.number_value = float(value)
        else:
            result.string_value = str(int(value))
    elif isinstance(value, float):
        result.number_value = float(value)
    elif isinstance(value, str):
        result.string_value = str(value)
    elif isinstance(value, bytes):
        result.string_value = base64.b64encode(value).decode("ascii")
    elif isinstance(value, list):
        from btexec.server.cel.pacing import paced  # here: the cel package imports this module

        result.list_value.SetInParent()
        for item in paced(value):  # a result may be large (up to the CEL cost limit)
            fill_value(result.list_value.values.add(), item)
    elif isinstance(value, dict):
        from btexec.server.cel.pacing import paced

        result.struct_value.SetInParent()
        for key, item in paced(value.items()):
            fill_value(result.struct_value.fields[_key_text(key)], item)
    elif isinstance(value, datetime.datetime):
        result.string_value = format_timestamp(value)
    elif isinstance(value, datetime.timedelta):
        result.string_value = format_duration(value)
    elif isinstance(value, type):
        result.string_value = type_value_name(value)
    else:
        raise ConversionError(f"cannot convert a CEL {cel_type_name(value)} to a JSON value")


def _key_text(key: Any) -> str:
    if isinstance(key, bool | celtypes.BoolType):
        return "true" if key else "false"
    return str(int(key)) if isinstance(key, int) else str(key)


_TYPE_VALUE_NAMES: dict[type, str] = {
    celtypes.BoolType: "bool",
    celtypes.IntType: "int",
    celtypes.UintType: "uint",
    celtypes.DoubleType: "double",
    celtypes.StringType: "string",
    celtypes.BytesType: "bytes",
    celtypes.ListType: "list",
    celtypes.MapType: "map",
    celtypes.MessageType: "map",
    celtypes.TimestampType: "google.protobuf.Timestamp",
    celtypes.DurationType: "google.protobuf.Duration",
    celtypes.TypeType: "type",
    type(None): "null_type",
}


def type_value_name(value: type) -> str:
    """The CEL name of a type value: 'int', 'google.protobuf.Timestamp', 'btexec.v1.Pose'."""
    return _TYPE_VALUE_NAMES.get(value, value.__name__)


def cel_to_any(value: Any) -> any_pb2.Any:
    """Packs a celpy value for the blackboard (Data nodes).

    bool -> BoolValue, int -> Int64Value, uint -> UInt64Value, double -> DoubleValue,
    string -> StringValue, bytes -> BytesValue, list -> ListValue, map -> Struct,
    timestamp/duration -> Timestamp/Duration, null -> Value(null), and a converted message
    back into its own message type.
    """
    message: Message
    if isinstance(value, bool | celtypes.BoolType):
        message = wrappers_pb2.BoolValue(value=bool(value))
    elif isinstance(value, celtypes.UintType):
        message = wrappers_pb2.UInt64Value(value=int(value))
    elif isinstance(value, int):
        message = wrappers_pb2.Int64Value(value=int(value))
    elif isinstance(value, float):
        message = wrappers_pb2.DoubleValue(value=float(value))
    elif isinstance(value, str):
        message = wrappers_pb2.StringValue(value=str(value))
    elif isinstance(value, bytes):
        message = wrappers_pb2.BytesValue(value=bytes(value))
    elif isinstance(value, datetime.datetime):
        seconds, nanos = divmod(time_nanos(value), _NANOS)
        message = timestamp_pb2.Timestamp(seconds=seconds, nanos=nanos)
    elif isinstance(value, datetime.timedelta):
        total = time_nanos(value)
        whole = abs(total) // _NANOS * (1 if total >= 0 else -1)
        message = duration_pb2.Duration(seconds=whole, nanos=total - whole * _NANOS)
    elif isinstance(value, list):
        message = struct_pb2.ListValue()
        for item in value:
            fill_value(message.values.add(), item)
    elif isinstance(value, OpaqueAny):
        return any_pb2.Any(value=value.data)  # already an Any: not packed again
    elif isinstance(value, MessageValue):
        from btexec.server.assignments import message_from_cel

        message = message_from_cel(value.descriptor, value, where=value.type_name)
    elif isinstance(value, dict):
        message = struct_pb2.Struct()
        for key, item in value.items():
            fill_value(message.fields[_key_text(key)], item)
    elif value is None:
        message = struct_pb2.Value(null_value=struct_pb2.NULL_VALUE)
    else:
        raise ConversionError(f"cannot store a CEL {cel_type_name(value)} on the blackboard")
    packed = any_pb2.Any()
    packed.Pack(message)
    return packed


def is_integral(value: float) -> bool:
    """Whether a double holds a whole number (no NaN, no infinity)."""
    number = float(value)  # celtypes.DoubleType refuses to compare with an int
    return math.isfinite(number) and number == math.floor(number)

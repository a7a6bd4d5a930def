"""Blackboard references: the CEL path to a value that may not exist yet.

A skill's ``.result`` (and a Loop's or Retry's counter) is a `BlackboardValue`.
Attribute and index access build a longer CEL path (``key.pose.z``, ``key[0]``,
``key.items[loop_counter_ab12]``), checked against the value's message
descriptor where it is known, so a typo fails where it is written and not at
run time on the server. ``str()`` gives the CEL text, so f-strings build
conditions; passed as a skill parameter, a reference becomes an assignment.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import NoReturn, cast

from btexec.v1.cel_names import CEL_RESERVED
from google.protobuf import descriptor as _descriptor
from google.protobuf.message import Message

FieldDescriptor = _descriptor.FieldDescriptor
Descriptor = _descriptor.Descriptor

_IDENTIFIER = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")

_WRAPPERS = {
    "google.protobuf.DoubleValue": "double",
    "google.protobuf.FloatValue": "double",
    "google.protobuf.Int64Value": "int",
    "google.protobuf.Int32Value": "int",
    "google.protobuf.UInt64Value": "uint",
    "google.protobuf.UInt32Value": "uint",
    "google.protobuf.BoolValue": "bool",
    "google.protobuf.StringValue": "string",
    "google.protobuf.BytesValue": "bytes",
    "google.protobuf.Timestamp": "timestamp",
    "google.protobuf.Duration": "duration",
}

_SCALARS = {
    FieldDescriptor.TYPE_DOUBLE: "double",
    FieldDescriptor.TYPE_FLOAT: "double",
    FieldDescriptor.TYPE_INT64: "int",
    FieldDescriptor.TYPE_INT32: "int",
    FieldDescriptor.TYPE_SINT64: "int",
    FieldDescriptor.TYPE_SINT32: "int",
    FieldDescriptor.TYPE_SFIXED64: "int",
    FieldDescriptor.TYPE_SFIXED32: "int",
    FieldDescriptor.TYPE_UINT64: "uint",
    FieldDescriptor.TYPE_UINT32: "uint",
    FieldDescriptor.TYPE_FIXED64: "uint",
    FieldDescriptor.TYPE_FIXED32: "uint",
    FieldDescriptor.TYPE_BOOL: "bool",
    FieldDescriptor.TYPE_STRING: "string",
    FieldDescriptor.TYPE_BYTES: "bytes",
    FieldDescriptor.TYPE_ENUM: "int",
}


def check_key(key: str, what: str = "blackboard key") -> str:
    """A blackboard key is a CEL variable: an identifier that is not a reserved word."""
    if not isinstance(key, str) or not _IDENTIFIER.match(key) or key in CEL_RESERVED:
        raise ValueError(
            f"{what} {key!r} is not usable in CEL: it must match [A-Za-z_][A-Za-z0-9_]* "
            "and not be a CEL reserved word"
        )
    return key


def key_prefix(name: str) -> str:
    """Turn a skill id (or any name) into the start of a valid blackboard key."""
    prefix = re.sub(r"[^A-Za-z0-9_]", "_", name) or "value"
    return prefix if not prefix[0].isdigit() else f"_{prefix}"


@dataclass(frozen=True)
class Shape:
    """What is known about the value at a CEL path, as CEL sees it.

    kind is "message" (descriptor set), "list" or "map" (element set), "scalar"
    (cel_type set) or "dynamic" (nothing known: every access is allowed).
    """

    kind: str
    descriptor: Descriptor | None = None
    element: Shape | None = None
    cel_type: str = ""

    def describe(self) -> str:
        if self.kind == "message" and self.descriptor is not None:
            return self.descriptor.full_name
        if self.kind == "list":
            return f"list of {self.element.describe()}" if self.element else "list"
        if self.kind == "map":
            return f"map of {self.element.describe()}" if self.element else "map"
        if self.kind == "scalar":
            return self.cel_type
        return "a value of unknown type"


DYNAMIC = Shape("dynamic")


def shape_of_message(descriptor: Descriptor | None) -> Shape:
    """The CEL view of a message type: wrappers are plain values, Struct a map, and so on."""
    if descriptor is None:
        return DYNAMIC
    name = descriptor.full_name
    if name in _WRAPPERS:
        return Shape("scalar", cel_type=_WRAPPERS[name])
    if name == "google.protobuf.Struct":
        return Shape("map", element=DYNAMIC)
    if name == "google.protobuf.ListValue":
        return Shape("list", element=DYNAMIC)
    if name in ("google.protobuf.Value", "google.protobuf.Any"):
        return DYNAMIC
    return Shape("message", descriptor=descriptor)


def shape_of_element(field: FieldDescriptor) -> Shape:
    """The CEL view of one element of a field (the field itself when not repeated)."""
    if field.type == FieldDescriptor.TYPE_MESSAGE:
        return shape_of_message(message_type_of(field))
    return Shape("scalar", cel_type=_SCALARS.get(field.type, "value"))


def shape_of_field(field: FieldDescriptor) -> Shape:
    """The CEL view of a message field (repeated fields are lists, map fields maps)."""
    if field.is_repeated:
        entry = field.message_type
        if entry is not None and entry.GetOptions().map_entry:
            return Shape("map", element=shape_of_element(entry.fields_by_name["value"]))
        return Shape("list", element=shape_of_element(field))
    return shape_of_element(field)


def descriptor_of(value_type: Descriptor | Message | type[Message]) -> Descriptor:
    """The message descriptor of a message, a message class or a descriptor."""
    if isinstance(value_type, Descriptor):
        return value_type
    return cast(Descriptor, value_type.DESCRIPTOR)


def message_type_of(field: FieldDescriptor) -> Descriptor:
    """The message type of a message field (which always has one)."""
    return cast(Descriptor, field.message_type)


class BlackboardValue:
    """A reference to a blackboard value, or to a part of one, by its CEL path.

    ``BlackboardValue("estimate_pose_result", PoseResult)`` refers to a key; a
    skill's ``.result`` and the Loop/Retry counters are built this way. The value
    need not exist yet: the reference is only text until the executive evaluates
    it. Field names win over the few methods below, so a field named like one
    is still reachable with ``ref["name"]``.
    """

    __slots__ = ("_key", "_path", "_shape", "_value_type")
    _key: str
    _path: str
    _shape: Shape
    _value_type: Descriptor | None

    def __init__(
        self,
        key: str,
        value_type: Descriptor | type[Message] | None = None,
        *,
        _path: str | None = None,
        _shape: Shape | None = None,
    ) -> None:
        descriptor = None if value_type is None else descriptor_of(value_type)
        object.__setattr__(self, "_key", check_key(key))
        object.__setattr__(self, "_path", _path if _path is not None else key)
        object.__setattr__(
            self, "_shape", _shape if _shape is not None else shape_of_message(descriptor)
        )
        object.__setattr__(self, "_value_type", descriptor if _path is None else None)

    # --- what the reference is -------------------------------------------------------------

    @property
    def blackboard_key(self) -> str:
        """The key on the blackboard this path starts from."""
        return self._key

    @property
    def is_toplevel_value(self) -> bool:
        """True for a whole blackboard value, False for a part of one."""
        return self._path == self._key

    @property
    def value_type(self) -> Descriptor | None:
        """The message type of a whole value, where known."""
        return self._value_type

    def value_access_path(self) -> str:
        """The CEL text of the reference (the same as ``str()``)."""
        return self._path

    # --- building longer paths -------------------------------------------------------------

    def _child(self, path: str, shape: Shape) -> BlackboardValue:
        return BlackboardValue(self._key, _path=path, _shape=shape)

    def _field_names(self) -> list[str]:
        shape = self._shape
        if shape.kind == "message" and shape.descriptor is not None:
            return sorted(field.name for field in shape.descriptor.fields)
        return []

    def _field(self, name: str) -> BlackboardValue:
        shape = self._shape
        if shape.kind == "message" and shape.descriptor is not None:
            field = shape.descriptor.fields_by_name.get(name)
            if field is None:
                fields = ", ".join(self._field_names()) or "none"
                raise AttributeError(
                    f"{self._path} is a {shape.descriptor.full_name}, which has no field "
                    f"{name!r} (fields: {fields})"
                )
            return self._child(f"{self._path}.{name}", shape_of_field(field))
        if shape.kind in ("map", "dynamic"):
            element = shape.element if shape.kind == "map" and shape.element else DYNAMIC
            if not _IDENTIFIER.match(name) or name in CEL_RESERVED:
                raise AttributeError(f"{name!r} cannot follow a '.' in CEL; use {self._path}[...]")
            return self._child(f"{self._path}.{name}", element)
        raise AttributeError(f"{self._path} is a {shape.describe()}; it has no field {name!r}")

    def __getattr__(self, name: str) -> BlackboardValue:
        if name.startswith("_"):
            shape: Shape = object.__getattribute__(self, "_shape")
            known = shape.descriptor.fields_by_name if shape.descriptor is not None else {}
            if name.startswith("__") or name not in known:
                raise AttributeError(name)
        return self._field(name)

    def __getitem__(self, index: int | str | BlackboardValue) -> BlackboardValue:
        shape = self._shape
        if isinstance(index, bool) or not isinstance(index, int | str | BlackboardValue):
            raise TypeError(
                f"{self._path}[...]: an index must be an int, a str or a blackboard "
                f"reference, not {type(index).__name__}"
            )
        if shape.kind == "message":
            if isinstance(index, str):
                return self._field(index)
            raise TypeError(
                f"{self._path} is a {shape.describe()}, not a list; index it by field name"
            )
        if shape.kind == "scalar":
            raise TypeError(f"{self._path} is a {shape.describe()}; it cannot be indexed")
        element = shape.element or DYNAMIC
        if isinstance(index, BlackboardValue):
            text = index.value_access_path()
        elif isinstance(index, int):
            text = str(index)
        elif shape.kind == "map":
            text = json.dumps(index)
        else:
            # As in the reference library, a str index into a list is CEL text.
            text = index
        return self._child(f"{self._path}[{text}]", element)

    def __dir__(self) -> list[str]:
        return sorted(
            {*self._field_names(), "blackboard_key", "is_toplevel_value", "value_type"}
            | {"value_access_path"}
        )

    # --- behaving as CEL text --------------------------------------------------------------

    def __str__(self) -> str:
        return self._path

    def __format__(self, spec: str) -> str:
        return format(str(self), spec)

    def __repr__(self) -> str:
        return f"BlackboardValue({self._path!r}: {self._shape.describe()})"

    def __add__(self, other: object) -> str:
        if isinstance(other, str | BlackboardValue | CelExpression):
            return str(self) + str(other)
        return NotImplemented

    def __radd__(self, other: object) -> str:
        if isinstance(other, str):
            return other + str(self)
        return NotImplemented

    def __setattr__(self, name: str, value: object) -> NoReturn:
        raise AttributeError(
            f"cannot assign {self._path}.{name}: a blackboard reference is read-only "
            "(write values with a Data node or a skill)"
        )

    def __iter__(self) -> NoReturn:
        raise TypeError(
            f"{self._path} is a blackboard reference, not a list; index it or read it with "
            "executive.get_value(...)"
        )

    def __bool__(self) -> NoReturn:
        raise TypeError(
            f"{self._path} is a blackboard reference and has no truth value here; use "
            "BT.Blackboard(...) for a condition or executive.get_value(...) for its value"
        )

    def __copy__(self) -> BlackboardValue:
        return self

    def __deepcopy__(self, memo: dict[int, object]) -> BlackboardValue:
        return self


class CelExpression:
    """CEL text to be evaluated by the executive, e.g. ``CelExpression("a.score * 2.0")``.

    Passed as a skill parameter it becomes an assignment, like a reference.
    """

    __slots__ = ("text",)

    def __init__(self, text: str | BlackboardValue | CelExpression) -> None:
        if not isinstance(text, str | BlackboardValue | CelExpression):
            raise TypeError(f"a CEL expression is text, not {type(text).__name__}")
        self.text = str(text)
        if not self.text.strip():
            raise ValueError("a CEL expression must not be empty")

    def __str__(self) -> str:
        return self.text

    def __repr__(self) -> str:
        return f"CelExpression({self.text!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, CelExpression) and other.text == self.text

    def __hash__(self) -> int:
        return hash(self.text)


def shape_of(value: BlackboardValue) -> Shape:
    """What is known about a reference's type (kept off the reference to leave names free)."""
    return value._shape

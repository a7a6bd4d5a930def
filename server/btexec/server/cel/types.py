"""Protobuf type names in CEL expressions: message types, enum types and enum constants.

celpy has no type provider: ``pkg.Pose{x: 1.0}``, ``pkg.Status.FAILED`` and ``type(m) ==
pkg.Pose`` mean nothing to it. btexec resolves such names against the protobuf types in the
executive's default descriptor pool (btexec's own messages, the well-known types, and any
generated module the process has imported), with CEL's container rules: in container
``a.b``, ``N`` is looked up as ``a.b.N``, ``a.N``, ``N``; ``.N`` only as ``N``.

* A message type is a type value (``cel_values.message_type_value``), equal only to itself.
* Enum constants are ints (CEL's "legacy" enums, as btexec converts enum fields).
* Message literals and enum conversions are built by ``messages.py``.

Names are resolved once, when the expression is compiled (:func:`resolve_names`); the
look-ups are cached per (container, name), hits and misses alike, in a bounded cache.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from typing import Any, cast

import lark
from btexec.server.cel.pacing import paced
from btexec.server.cel.tree import Tree, subtrees
from btexec.server.cel_values import message_type_value
from celpy import celtypes
from google.protobuf import descriptor_pool
from google.protobuf.descriptor import Descriptor, EnumDescriptor
from google.protobuf.descriptor_pool import DescriptorPool

# btexec's own messages are always nameable: load their modules into the default pool (the
# executive imports most of them anyway; a tool or test that uses CEL alone may not have).
_BTEXEC_PROTOS = (
    "audit",
    "behavior_tree",
    "blackboard",
    "diagnostics",
    "executive",
    "skill",
    "tree_registry",
    "world",
)
for _name in _BTEXEC_PROTOS:
    importlib.import_module(f"btexec.v1.{_name}_pb2")

_MISS = object()
_RESOLVED: dict[tuple[str | None, str, str], Any] = {}
_MAX_RESOLVED = 4096  # cached look-ups (hits and misses); emptied when full


def _candidates(container: str | None, name: str) -> list[str]:
    """CEL's resolution order: ``a.b.N``, ``a.N``, ``N`` in container ``a.b``; ``.N`` is ``N``."""
    if name.startswith("."):
        return [name[1:]]
    found = []
    prefix = container or ""
    while prefix:
        found.append(f"{prefix}.{name}")
        prefix = prefix.rpartition(".")[0]
    found.append(name)
    return found


def _resolved(
    container: str | None, name: str, kind: str, find: Callable[[DescriptorPool, str], Any]
) -> Any:
    """The first of ``name``'s candidates that ``find`` knows in the default pool (``find``
    returns None for one it does not), or None; cached per (container, name, kind)."""
    key = (container, name, kind)
    found = _RESOLVED.get(key, _MISS)
    if found is _MISS:
        found = None
        pool = descriptor_pool.Default()
        for candidate in _candidates(container, name):
            found = find(pool, candidate)
            if found is not None:
                break
        if len(_RESOLVED) >= _MAX_RESOLVED:
            _RESOLVED.clear()  # expressions are user text: never let the cache grow without end
        _RESOLVED[key] = found
    return found


def _message_type(pool: DescriptorPool, full_name: str) -> Descriptor | None:
    try:
        return pool.FindMessageTypeByName(full_name)
    except KeyError:
        return None


def _enum_type(pool: DescriptorPool, full_name: str) -> EnumDescriptor | None:
    try:
        return pool.FindEnumTypeByName(full_name)
    except KeyError:
        return None


def _enum_constant(pool: DescriptorPool, full_name: str) -> Any:
    enum_name, _, value_name = full_name.rpartition(".")
    enum = _enum_type(pool, enum_name) if enum_name else None
    value = enum.values_by_name.get(value_name) if enum is not None else None
    return celtypes.IntType(value.number) if value is not None else None


def resolve_message(container: str | None, name: str) -> Descriptor | None:
    """The message type ``name`` names in ``container``, or None."""
    return cast("Descriptor | None", _resolved(container, name, "message", _message_type))


def resolve_enum_constant(container: str | None, name: str) -> Any:
    """The int of enum constant ``name`` (``pkg.Enum.VALUE``) in ``container``, or None."""
    return _resolved(container, name, "enum", _enum_constant)


def resolve_enum(container: str | None, name: str) -> EnumDescriptor | None:
    """The enum type ``name`` names in ``container``, or None."""
    return cast("EnumDescriptor | None", _resolved(container, name, "enum type", _enum_type))


@dataclasses.dataclass
class Names:
    """What the names of one expression resolve to, found when it is compiled.

    Keys are ``id()`` of parse-tree nodes. ``values``: a name or selection chain that is a
    message type (its type value) or an enum constant (its int), used only where the name is
    not a variable; ``messages``: the type of each message literal; ``enums``: the enum type
    of each call such as ``pkg.Enum(2)``.
    """

    values: dict[int, Any] = dataclasses.field(default_factory=dict)
    messages: dict[int, Descriptor] = dataclasses.field(default_factory=dict)
    enums: dict[int, EnumDescriptor] = dataclasses.field(default_factory=dict)


def resolve_names(root: Tree, container: str | None) -> Names:
    """Resolves every qualified name in ``root`` once (at compile time, in ``container``).

    Chains are named bottom-up in one pass, so a deep ``a.b.c...`` costs its length, not its
    square, and evaluation only looks the node up.
    """
    nodes = list(subtrees(root))
    names: dict[int, str] = {}
    for node in reversed(nodes):  # subtrees yields a node before its descendants
        kind = node.data
        children = node.children
        if kind == "primary" and children and isinstance(children[0], lark.Tree):
            child = children[0]
            if child.data == "ident":
                names[id(node)] = str(child.children[0])
            elif child.data == "dot_ident":
                names[id(node)] = "." + str(child.children[0])
        elif kind == "member" and len(children) == 1:
            inner = names.get(id(children[0]))
            if inner is not None:
                names[id(node)] = inner
        elif kind == "member_dot":
            inner = names.get(id(children[0]))
            if inner is not None:
                names[id(node)] = f"{inner}.{children[1]}"
    found = Names()
    for node in paced(nodes):
        kind = node.data
        name = names.get(id(node))
        if name is not None and kind in ("primary", "member_dot"):
            descriptor = resolve_message(container, name)
            if descriptor is not None:
                found.values[id(node)] = message_type_value(descriptor)
            elif kind == "member_dot":
                constant = resolve_enum_constant(container, name)
                if constant is not None:
                    found.values[id(node)] = constant
        elif kind == "member_object":
            target = names.get(id(node.children[0]))
            descriptor = None if target is None else resolve_message(container, target)
            if descriptor is not None:
                found.messages[id(node)] = descriptor
        elif kind in ("ident_arg", "dot_ident_arg"):
            prefix = "." if kind == "dot_ident_arg" else ""
            enum = resolve_enum(container, prefix + str(node.children[0]))
            if enum is not None:
                found.enums[id(node)] = enum
        elif kind == "member_dot_arg":
            target = names.get(id(node.children[0]))
            enum = (
                None if target is None else resolve_enum(container, f"{target}.{node.children[1]}")
            )
            if enum is not None:
                found.enums[id(node)] = enum
    return found

"""Behavior trees as files: protobuf JSON (``.json``) and text format (``.txtpb``).

A tree file holds one ``btexec.v1.BehaviorTree``. Task parameters are ``Any``
messages of the skills' own types, so reading and writing them needs those
types: pass a descriptor pool built from the skill catalog
(``descriptor_pool(skill.file_descriptor_set for skill in skills)``); without
one the process's default pool is used (well-known types and any generated
module already imported). Every error is a TreeFileError whose one-line
message names the file and, where the parser knows it, the line and field.

JSON keys are written as the proto field names (``return_value_name``), the
same spelling grpcurl prints through the executive's reflection; both
spellings are accepted when reading.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Protocol

from btexec.client.descriptors import load_files
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from google.protobuf import descriptor_pb2, descriptor_pool, json_format, text_format

_UNKNOWN_TYPE_MARKERS = ("unknown message type", "not found in descriptor pool")
_FIELD_CHAIN = re.compile(r"(Failed to parse \w+ field: )+")

__all__ = [
    "FORMATS",
    "TreeFileError",
    "UnknownTypeError",
    "descriptor_pool_for",
    "format_tree",
    "load_tree",
    "parse_tree",
    "save_tree",
    "tree_format",
]

# Suffix -> format name. .textproto and .pbtxt are the other common spellings of text format.
FORMATS: dict[str, str] = {
    ".json": "json",
    ".txtpb": "txtpb",
    ".textproto": "txtpb",
    ".pbtxt": "txtpb",
}


class TreeFileError(ValueError):
    """A tree file that cannot be read or written; the message names the file and the fault."""


class UnknownTypeError(TreeFileError):
    """The tree holds an Any (e.g. Task parameters) whose type the descriptor pool lacks.

    Retry with the skill catalog's pool (``descriptor_pool_for``).
    """


class HasProto(Protocol):
    """Anything that builds a BehaviorTree proto (the client's BehaviorTree does)."""

    def proto(self) -> bt_pb2.BehaviorTree: ...


def tree_format(path: str | os.PathLike[str]) -> str:
    """'json' or 'txtpb' from the file's suffix; TreeFileError for any other suffix."""
    suffix = Path(path).suffix.lower()
    try:
        return FORMATS[suffix]
    except KeyError:
        known = ", ".join(FORMATS)
        raise TreeFileError(
            f"{path}: unknown tree file suffix {suffix or '(none)'!r}; use one of {known}"
        ) from None


def descriptor_pool_for(
    sets: Iterable[descriptor_pb2.FileDescriptorSet],
) -> descriptor_pool.DescriptorPool:
    """A pool holding the files of `sets` (e.g. every skill's file_descriptor_set).

    Files are added once each, dependencies first; a dependency no set carries
    (a well-known type) is copied from the default pool.
    """
    files: dict[str, descriptor_pb2.FileDescriptorProto] = {}
    for fds in sets:
        for file in fds.file:
            files.setdefault(file.name, file)
    pool = descriptor_pool.DescriptorPool()
    try:
        load_files(pool, files, {}, "the skills")
    except ValueError as error:
        raise TreeFileError(str(error)) from None
    return pool


def parse_tree(
    text: str,
    fmt: str,
    source: str = "<string>",
    pool: descriptor_pool.DescriptorPool | None = None,
    *,
    ignore_unknown_fields: bool = False,
) -> bt_pb2.BehaviorTree:
    """The BehaviorTree in `text` ('json' or 'txtpb'); `source` names it in errors.

    ignore_unknown_fields skips fields no message has (for tools that only need the
    structure); by default they are errors.
    """
    tree = bt_pb2.BehaviorTree()
    try:
        if fmt == "json":
            json_format.Parse(
                text, tree, ignore_unknown_fields=ignore_unknown_fields, descriptor_pool=pool
            )
        elif fmt == "txtpb":
            text_format.Parse(
                text, tree, descriptor_pool=pool, allow_unknown_field=ignore_unknown_fields
            )
        else:
            raise TreeFileError(f"{source}: unknown tree format {fmt!r} (json or txtpb)")
    except json_format.ParseError as error:
        raise _parse_error(source, "protobuf JSON", _one_line(error)) from None
    except text_format.ParseError as error:
        text = _one_line(error)
        raise _parse_error(
            source, "protobuf text format", f"line {text}" if text[:1].isdigit() else text
        ) from None
    except (TypeError, KeyError) as error:  # e.g. an Any whose type the pool does not know
        raise _parse_error(source, "a tree file", _one_line(error)) from None
    if not tree.HasField("root"):
        raise TreeFileError(f"{source}: the tree has no root node")
    return tree


def load_tree(
    path: str | os.PathLike[str],
    pool: descriptor_pool.DescriptorPool | None = None,
    *,
    ignore_unknown_fields: bool = False,
) -> bt_pb2.BehaviorTree:
    """Reads the tree in `path`; the format comes from the suffix (.json, .txtpb)."""
    fmt = tree_format(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as error:
        raise TreeFileError(f"{path}: cannot read: {error.strerror or error}") from None
    except UnicodeDecodeError as error:
        raise TreeFileError(f"{path}: not UTF-8 text (byte {error.start})") from None
    return parse_tree(text, fmt, str(path), pool, ignore_unknown_fields=ignore_unknown_fields)


def format_tree(
    tree: bt_pb2.BehaviorTree | HasProto,
    fmt: str,
    pool: descriptor_pool.DescriptorPool | None = None,
) -> str:
    """The tree as 'json' (proto field names, indented) or 'txtpb' text."""
    message = _as_proto(tree)
    try:
        if fmt == "json":
            return (
                json_format.MessageToJson(
                    message, preserving_proto_field_name=True, indent=2, descriptor_pool=pool
                )
                + "\n"
            )
        if fmt == "txtpb":
            header = "# proto-file: btexec/v1/behavior_tree.proto\n"
            header += "# proto-message: btexec.v1.BehaviorTree\n\n"
            return header + text_format.MessageToString(message, descriptor_pool=pool)
    except (TypeError, KeyError) as error:
        raise TreeFileError(f"cannot write the tree: {_one_line(error)}") from None
    raise TreeFileError(f"unknown tree format {fmt!r} (json or txtpb)")


def save_tree(
    tree: bt_pb2.BehaviorTree | HasProto,
    path: str | os.PathLike[str],
    pool: descriptor_pool.DescriptorPool | None = None,
) -> Path:
    """Writes `tree` to `path` in the format its suffix names; returns the path."""
    fmt = tree_format(path)
    try:
        text = format_tree(tree, fmt, pool)
    except TreeFileError as error:
        raise TreeFileError(f"{path}: {error}") from None
    target = Path(path)
    try:
        target.write_text(text, encoding="utf-8")
    except OSError as error:
        raise TreeFileError(f"{path}: cannot write: {error.strerror or error}") from None
    return target


def _parse_error(source: str, form: str, text: str) -> TreeFileError:
    unknown = any(marker in text for marker in _UNKNOWN_TYPE_MARKERS)
    cls = UnknownTypeError if unknown else TreeFileError
    return cls(f"{source}: not a BehaviorTree in {form}: {text}")


def _as_proto(tree: bt_pb2.BehaviorTree | HasProto) -> bt_pb2.BehaviorTree:
    if isinstance(tree, bt_pb2.BehaviorTree):
        return tree
    proto = getattr(tree, "proto", None)
    if proto is None:
        raise TreeFileError(
            f"expected a BehaviorTree (proto or client tree), not {type(tree).__name__}"
        )
    message = proto()
    if not isinstance(message, bt_pb2.BehaviorTree):
        raise TreeFileError(
            f"{type(tree).__name__}.proto() gave {type(message).__name__}, not a BehaviorTree"
        )
    return message


def _one_line(error: BaseException) -> str:
    """The parser's message on one line, without protobuf's "Failed to parse x field:" chain."""
    text = str(error.args[0]) if isinstance(error, KeyError) and error.args else str(error)
    text = _FIELD_CHAIN.sub("", " ".join(text.split()))
    return text.replace("Can not find message descriptor by type_url:", "unknown message type")

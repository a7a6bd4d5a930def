"""`btexec graph FILE|OP`: a picture of a tree file, or of an operation with its node states.

Formats: Graphviz DOT (the default), SVG (drawn by btexec itself, no Graphviz
needed) and Mermaid (for pasting into Markdown). The format follows the
output file's suffix (.dot/.gv, .svg, .mmd/.md) unless --format says.

An operation's picture fills each node with its state's colour and names the
failure reason of a failed node. A tree file is drawn without the executive
when it can be read alone; skill parameter types it does not know are then
fetched from the executive, or, if that is unreachable, left out (a picture
shows the skill, not its parameters).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import grpc
from btexec.client.cli._common import (
    EXIT_OK,
    CommandError,
    add_command,
    connected,
    metadata,
    operation_name,
    operation_state_name,
    refusal,
)
from btexec.client.cli._model import build
from btexec.client.cli._pictures import RENDERERS
from btexec.client.tree_files import FORMATS, UnknownTypeError, load_tree
from btexec.v1 import behavior_tree_pb2 as bt
from google.protobuf import descriptor_pb2, descriptor_pool

SUFFIXES = {".dot": "dot", ".gv": "dot", ".svg": "svg", ".mmd": "mermaid", ".md": "mermaid"}
_TYPE_NAME = re.compile(r"(?:type\.googleapis\.com/|Type )([A-Za-z_][\w.]*)")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = add_command(sub, "graph", "draw a tree or an operation", __doc__ or "", handle)
    parser.add_argument(
        "target", metavar="FILE|OP", help="a tree file (.json, .txtpb) or an operation id"
    )
    parser.add_argument("-f", "--format", choices=sorted(RENDERERS), help="dot, svg or mermaid")
    parser.add_argument("-o", "--output", metavar="PATH", help="write here (default: stdout)")


def _format(args: argparse.Namespace) -> str:
    if args.format:
        return str(args.format)
    if args.output:
        suffix = Path(args.output).suffix.lower()
        if suffix not in SUFFIXES:
            raise CommandError(
                f"--output {args.output}: cannot tell the format from {suffix or 'no suffix'!r}; "
                "give --format dot, svg or mermaid"
            )
        return SUFFIXES[suffix]
    return "dot"


def _is_file(target: str) -> bool:
    return Path(target).suffix.lower() in FORMATS or Path(target).is_file()


def handle(args: argparse.Namespace) -> int:
    fmt = _format(args)
    if _is_file(args.target):
        tree = _tree_file(args.target, args.address)
        caption = Path(args.target).name
    else:
        name = operation_name(args.target)
        neither = f"{args.target!r} is neither a tree file nor a known operation"
        with (
            connected(args.address) as client,
            refusal(grpc.StatusCode.NOT_FOUND, say=lambda details: f"{neither}: {details}"),
        ):
            operation = client.get_operation(name)
        meta = metadata(operation)
        tree = meta.behavior_tree
        caption = f"{name} {operation_state_name(meta.state)}"
    picture = RENDERERS[fmt](build(tree), caption)
    if args.output:
        try:
            Path(args.output).write_text(picture, encoding="utf-8")
        except OSError as error:
            raise CommandError(f"--output {args.output}: {error.strerror or error}") from None
        print(f"wrote {args.output} ({fmt})", file=sys.stderr)
    else:
        sys.stdout.write(picture)
    return EXIT_OK


def _tree_file(path: str, address: str) -> bt.BehaviorTree:
    try:
        return load_tree(path)
    except UnknownTypeError:
        pass
    with connected(address) as client:
        try:
            return load_tree(path, client.pool())
        except grpc.RpcError:
            return _structure_only(path)


def _structure_only(path: str) -> bt.BehaviorTree:
    """The tree with every Any of an unknown type kept as its type URL and no content.

    Each unknown type gets an empty stand-in message and unknown fields are
    ignored, so the structure (the part a picture shows) reads exactly.
    """
    pool = descriptor_pool.DescriptorPool()
    added: set[str] = set()
    for _ in range(100):
        try:
            return load_tree(path, pool, ignore_unknown_fields=True)
        except UnknownTypeError as error:
            match = _TYPE_NAME.search(str(error))
            if match is None or match.group(1) in added:
                raise
            full_name = match.group(1)
            package, _, message = full_name.rpartition(".")
            file = descriptor_pb2.FileDescriptorProto(
                name=f"btexec-graph-stand-in/{full_name}.proto", package=package, syntax="proto3"
            )
            file.message_type.add(name=message)
            pool.Add(file)
            added.add(full_name)
    raise CommandError(f"{path}: too many unknown parameter types")

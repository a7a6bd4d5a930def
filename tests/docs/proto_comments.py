"""The comments of protos/btexec/v1, read from the .proto sources by protoc (with source
info), keyed by element: what docs/nodes.md is generated from and checked against, and
what the API-comment test counts. One reading, so the doc and the proto cannot drift."""

from __future__ import annotations

import functools
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from google.protobuf import descriptor_pb2

from tests.support.processes import PYTHON, REPO

PROTOS = REPO / "protos"
PACKAGE_DIR = PROTOS / "btexec" / "v1"
DEPS = REPO / "build" / "proto-deps"

# Field numbers of descriptor.proto, as used in SourceCodeInfo.Location.path.
_FILE_MESSAGE, _FILE_ENUM, _FILE_SERVICE = 4, 5, 6
_MSG_FIELD, _MSG_NESTED, _MSG_ENUM, _MSG_ONEOF = 2, 3, 4, 8
_ENUM_VALUE, _SERVICE_METHOD = 2, 2


@dataclass(frozen=True)
class Element:
    """One commentable element: its kind ("message", "field", "oneof", "enum", "enum value",
    "service", "rpc"), full name, file and line (1-based), and its leading comment."""

    kind: str
    name: str
    file: str
    line: int
    comment: str


def _descriptor_set() -> descriptor_pb2.FileDescriptorSet:
    """Every btexec/v1 file, compiled by grpc_tools' protoc with source info."""
    sources = sorted(str(p.relative_to(PROTOS)) for p in PACKAGE_DIR.glob("*.proto"))
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "set.binpb"
        code = (
            "import sys, pathlib; from grpc_tools import protoc; "
            "wkt = pathlib.Path(protoc.__file__).parent / '_proto'; "
            "sys.exit(protoc.main(['protoc', f'-I{wkt}'] + sys.argv[1:]))"
        )
        argv = [PYTHON, "-c", code, f"-I{PROTOS}", f"-I{DEPS}", "--include_source_info"]
        argv += [f"--descriptor_set_out={out}", *sources]
        result = subprocess.run(argv, capture_output=True, text=True, check=False)
        if result.returncode != 0:
            raise RuntimeError(f"protoc failed:\n{result.stderr}")
        return descriptor_pb2.FileDescriptorSet.FromString(out.read_bytes())


def _clean(comment: str) -> str:
    """A comment's text: each line without the one space after //, ends stripped."""
    lines = [line[1:] if line.startswith(" ") else line for line in comment.split("\n")]
    return "\n".join(lines).strip()


def _walk(file: descriptor_pb2.FileDescriptorProto) -> dict[tuple[int, ...], tuple[str, str]]:
    """Source path -> (kind, full name) of every commentable element of a file."""
    found: dict[tuple[int, ...], tuple[str, str]] = {}

    def enum(path: tuple[int, ...], value: descriptor_pb2.EnumDescriptorProto, scope: str) -> None:
        name = f"{scope}.{value.name}"
        found[path] = ("enum", name)
        for i, item in enumerate(value.value):
            # Enum values live in their enum's enclosing scope, as protoc names them.
            found[(*path, _ENUM_VALUE, i)] = ("enum value", f"{scope}.{item.name}")

    def message(path: tuple[int, ...], value: descriptor_pb2.DescriptorProto, scope: str) -> None:
        name = f"{scope}.{value.name}"
        found[path] = ("message", name)
        for i, field in enumerate(value.field):
            found[(*path, _MSG_FIELD, i)] = ("field", f"{name}.{field.name}")
        for i, oneof in enumerate(value.oneof_decl):
            if not any(f.proto3_optional for f in value.field if f.oneof_index == i):
                found[(*path, _MSG_ONEOF, i)] = ("oneof", f"{name}.{oneof.name}")
        for i, nested in enumerate(value.nested_type):
            if not nested.options.map_entry:
                message((*path, _MSG_NESTED, i), nested, name)
        for i, nested_enum in enumerate(value.enum_type):
            enum((*path, _MSG_ENUM, i), nested_enum, name)

    scope = file.package
    for i, value in enumerate(file.message_type):
        message((_FILE_MESSAGE, i), value, scope)
    for i, enum_value in enumerate(file.enum_type):
        enum((_FILE_ENUM, i), enum_value, scope)
    for i, service in enumerate(file.service):
        found[(_FILE_SERVICE, i)] = ("service", f"{scope}.{service.name}")
        for j, method in enumerate(service.method):
            rpc = f"{scope}.{service.name}.{method.name}"
            found[(_FILE_SERVICE, i, _SERVICE_METHOD, j)] = ("rpc", rpc)
    return found


@functools.cache
def elements() -> tuple[Element, ...]:
    """Every message, field, oneof, enum, enum value, service and RPC of btexec/v1."""
    result: list[Element] = []
    for file in _descriptor_set().file:
        if not file.name.startswith("btexec/v1/"):
            continue
        paths = _walk(file)
        located = {tuple(loc.path): loc for loc in file.source_code_info.location}
        for path, (kind, name) in paths.items():
            location = located.get(path)
            line = location.span[0] + 1 if location is not None else 0
            comment = _clean(location.leading_comments) if location is not None else ""
            result.append(Element(kind, name, file.name, line, comment))
    return tuple(result)


def comment(full_name: str) -> str:
    """The leading comment of one element ("btexec.v1.SequenceNode", "...children")."""
    for element in elements():
        if element.name == full_name:
            return element.comment
    raise KeyError(f"no element {full_name} in protos/btexec/v1")


if __name__ == "__main__":
    missing = [e for e in elements() if not e.comment]
    for element in missing:
        print(f"protos/{element.file}:{element.line}: {element.kind} {element.name}")
    print(f"{len(missing)} of {len(elements())} elements without a comment", file=sys.stderr)

"""Registered trees: behavior trees that Tasks call by id, like skills (docs/trees.md).

A tree's signature (TreeSignature: declared fields) becomes two messages,
`btexec.trees.<id>.Parameters` and `btexec.trees.<id>.Result`, in a descriptor pool of the
tree's own (one per registration, so re-registering with another signature never conflicts
with the classes operations already created hold). The tree is then described exactly as a
skill is (a btexec.v1.Skill: parameter_type, return_type, file_descriptor_set), which is
what makes a call to it look like a skill call everywhere: the compiler checks its
parameters and assignments with the skill's code and wording, and the client builds the
same typed class for it (`skills.pick(object="red_cube")`).

Field types may be scalars or message types a registered skill server describes (or
well-known types); those files are copied into the tree's pool and its
FileDescriptorSet. Values cross pools by full name (assignments.message_from_cel), so a
skill's Pose result can be assigned into a tree's Pose parameter.

This module holds the registry in memory; the service (services/tree_registry_service.py)
validates a registration by compiling the tree, writes it to the record, then calls
`put`. Nothing here imports the compiler: it only needs `get`.
"""

from __future__ import annotations

import keyword
import re
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from btexec.server.names import too_long
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import skill_pb2
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import Descriptor, FileDescriptor
from google.protobuf.message import Message

TREE_ID = re.compile(r"[a-zA-Z][a-zA-Z0-9_]*\Z")
"""A registered tree's id is a proto identifier: it names its messages' package."""
FIELD_NAME = re.compile(r"[a-zA-Z_][a-zA-Z0-9_]*\Z")
MAX_FIELDS = 100
PACKAGE = "btexec.trees"
F = descriptor_pb2.FieldDescriptorProto
SCALARS: dict[str, F.Type.ValueType] = {
    "double": F.TYPE_DOUBLE,
    "float": F.TYPE_FLOAT,
    "int32": F.TYPE_INT32,
    "int64": F.TYPE_INT64,
    "uint32": F.TYPE_UINT32,
    "uint64": F.TYPE_UINT64,
    "bool": F.TYPE_BOOL,
    "string": F.TYPE_STRING,
    "bytes": F.TYPE_BYTES,
}

DescriptorLookup = Callable[[str], Descriptor | None]
"""A message type by full name (the skills' pool, then the default pool), or None."""


class SignatureError(ValueError):
    """A signature that cannot be built; `path` names the field (e.g. `signature.parameters[1]
    .type`) and `message` the problem."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(f"{path}: {message}")
        self.path = path
        self.message = message


@dataclass
class RegisteredTree:
    """A registered tree and what a call to it needs, built once per registration."""

    tree: bt.BehaviorTree
    skill: skill_pb2.Skill  # the tree described as a skill (server_address empty)
    parameter_class: type[Message]
    return_class: type[Message] | None  # None: the signature declares no results
    register_time: float = field(default_factory=time.time)

    @property
    def tree_id(self) -> str:
        return self.tree.tree_id

    @property
    def return_value_expression(self) -> str:
        return self.tree.signature.return_value_expression

    def calls(self, is_tree: Callable[[str], bool]) -> list[str]:
        """The ids this tree's Tasks call that `is_tree` says are registered trees."""
        found = {
            node.task.call_behavior.skill_id
            for node in _tasks(self.tree)
            if is_tree(node.task.call_behavior.skill_id)
        }
        return sorted(found)


def check_tree_id(tree_id: str) -> str | None:
    """Why `tree_id` cannot be a registered tree's id, or None."""
    if not tree_id:
        return "tree_id: required (the id Tasks call the tree by)"
    if problem := too_long(tree_id, "tree_id"):
        return problem
    if not TREE_ID.match(tree_id):
        return (
            f"tree_id '{tree_id}' must match [a-zA-Z][a-zA-Z0-9_]* (it names the package "
            f"{PACKAGE}.<id> of the tree's messages)"
        )
    return None


def build(
    tree: bt.BehaviorTree, lookup: DescriptorLookup, register_time: float | None = None
) -> RegisteredTree:
    """The RegisteredTree of `tree` (copied); SignatureError for a bad id or signature."""
    problem = check_tree_id(tree.tree_id)
    if problem:
        raise SignatureError("tree.tree_id", problem)
    copy = bt.BehaviorTree()
    copy.CopyFrom(tree)
    signature = copy.signature
    expression = signature.return_value_expression
    if signature.results and not expression.strip():
        raise SignatureError(
            "tree.signature.return_value_expression",
            "required when the signature declares results (CEL whose value becomes the Result)",
        )
    if expression and not signature.results:
        raise SignatureError(
            "tree.signature.return_value_expression",
            "set, but the signature declares no results to return",
        )
    file, dependencies = _signature_file(copy.tree_id, signature, lookup)
    pool = descriptor_pool.DescriptorPool()
    files = descriptor_pb2.FileDescriptorSet()
    for dependency in dependencies:
        pool.Add(dependency)
        files.file.append(dependency)
    try:
        pool.Add(file)
    except (TypeError, ValueError) as error:  # protobuf's own check: should not happen
        raise SignatureError("tree.signature", f"cannot build its messages: {error}") from None
    files.file.append(file)
    package = f"{PACKAGE}.{copy.tree_id}"
    parameter_class = message_factory.GetMessageClass(
        pool.FindMessageTypeByName(f"{package}.Parameters")
    )
    return_class = None
    if signature.results:
        return_class = message_factory.GetMessageClass(
            pool.FindMessageTypeByName(f"{package}.Result")
        )
    skill = skill_pb2.Skill(
        id=copy.tree_id,
        description=signature.description or copy.name or f"registered tree {copy.tree_id}",
        parameter_type=f"{package}.Parameters",
        return_type=f"{package}.Result" if return_class is not None else "",
        file_descriptor_set=files,
        server_state=skill_pb2.SKILL_SERVER_STATE_SERVING,
    )
    return RegisteredTree(copy, skill, parameter_class, return_class, register_time or time.time())


def _signature_file(
    tree_id: str, signature: bt.TreeSignature, lookup: DescriptorLookup
) -> tuple[descriptor_pb2.FileDescriptorProto, list[descriptor_pb2.FileDescriptorProto]]:
    """The tree's .proto file (Parameters, Result) and the files it imports, these first."""
    file = descriptor_pb2.FileDescriptorProto(
        name=f"btexec/trees/{tree_id}.proto", package=f"{PACKAGE}.{tree_id}", syntax="proto3"
    )
    needed: dict[str, FileDescriptor] = {}
    messages = [("Parameters", "parameters", signature.parameters)]
    if signature.results:
        messages.append(("Result", "results", signature.results))
    for message_name, field_name, fields in messages:
        message = file.message_type.add(name=message_name)
        if len(fields) > MAX_FIELDS:
            raise SignatureError(
                f"tree.signature.{field_name}", f"{len(fields)} fields; at most {MAX_FIELDS}"
            )
        seen: set[str] = set()
        for number, declared in enumerate(fields, 1):
            where = f"tree.signature.{field_name}[{number - 1}]"
            _check_name(declared.name, where, seen)
            added = message.field.add(
                name=declared.name,
                number=number,
                label=F.LABEL_REPEATED if declared.repeated else F.LABEL_OPTIONAL,
            )
            scalar = SCALARS.get(declared.type)
            if scalar is not None:
                added.type = scalar
                continue
            descriptor = lookup(declared.type) if declared.type else None
            if descriptor is None:
                raise SignatureError(
                    f"{where}.type",
                    f"unknown type {declared.type!r} (a scalar: {', '.join(SCALARS)}; or the full"
                    " name of a message a registered skill server describes, or a well-known"
                    " type such as google.protobuf.Struct)",
                )
            added.type = F.TYPE_MESSAGE
            added.type_name = "." + descriptor.full_name
            needed[descriptor.file.name] = descriptor.file
    file.dependency.extend(sorted(needed))
    return file, _with_imports(needed.values())


def _check_name(name: str, where: str, seen: set[str]) -> None:
    if not FIELD_NAME.match(name):
        raise SignatureError(
            f"{where}.name", f"{name!r} is not a field name ([a-zA-Z_][a-zA-Z0-9_]*)"
        )
    if keyword.iskeyword(name) or name == "return_value_key":
        raise SignatureError(
            f"{where}.name", f"{name!r} cannot be a parameter (a Python keyword or reserved)"
        )
    if name in seen:
        raise SignatureError(f"{where}.name", f"duplicate field {name!r}")
    seen.add(name)


def _with_imports(files: Iterable[FileDescriptor]) -> list[descriptor_pb2.FileDescriptorProto]:
    """The files and everything they import, each after its imports, as protos."""
    ordered: list[descriptor_pb2.FileDescriptorProto] = []
    done: set[str] = set()

    def visit(file: FileDescriptor) -> None:
        if file.name in done:
            return
        done.add(file.name)
        for dependency in file.dependencies:
            visit(dependency)
        proto = descriptor_pb2.FileDescriptorProto()
        file.CopyToProto(proto)
        ordered.append(proto)

    for file in files:
        visit(file)
    return ordered


def _tasks(tree: bt.BehaviorTree) -> Iterable[bt.Node]:
    from btexec.server.tree_walk import walk_nodes

    return (node for _, node in walk_nodes(tree) if node.WhichOneof("kind") == "task")


class TreeRegistry:
    """The registered trees by id (in memory; the record holds them across restarts)."""

    def __init__(self) -> None:
        self._trees: dict[str, RegisteredTree] = {}

    def get(self, tree_id: str) -> RegisteredTree | None:
        return self._trees.get(tree_id)

    def put(self, registered: RegisteredTree) -> None:
        self._trees[registered.tree_id] = registered

    def remove(self, tree_id: str) -> bool:
        return self._trees.pop(tree_id, None) is not None

    def ids(self) -> list[str]:
        return sorted(self._trees)

    def all(self) -> list[RegisteredTree]:
        return [self._trees[tree_id] for tree_id in sorted(self._trees)]

    def with_candidate(self, candidate: RegisteredTree) -> TreeLookup:
        """This registry as it would be with `candidate` registered (to validate it)."""
        return TreeLookup({**self._trees, candidate.tree_id: candidate})

    def describe(self, registered: RegisteredTree) -> skill_pb2.Skill:
        return registered.skill


class TreeLookup:
    """A read-only view of registered trees (the compiler's `trees`)."""

    def __init__(self, trees: dict[str, RegisteredTree]) -> None:
        self._trees = trees

    def get(self, tree_id: str) -> RegisteredTree | None:
        return self._trees.get(tree_id)

"""Registered trees from the client: declare a signature, register, list, get, delete.

A registered tree is called like a skill (docs/trees.md): once registered it is in the
skills catalog (``solution.skills.pick(object="red_cube")``, typed parameters, ``.result``)
because the executive describes it as a btexec.v1.Skill. Inside the tree, its parameters
are at ``params`` (`PARAMS`: ``PARAMS.object`` is the CEL ``params.object``).

Field types are written as the executive takes them: a scalar name ("double", "string",
...), a message full name, or a message class; a trailing "[]" makes a repeated field.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeAlias, TypedDict

import grpc
from btexec.client.blackboard_value import BlackboardValue
from btexec.client.connection import unary
from btexec.client.depth import check_request
from btexec.client.errors import rejected
from btexec.client.tree import as_tree
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import tree_registry_pb2 as tr_pb2
from btexec.v1 import tree_registry_pb2_grpc as tr_grpc
from google.protobuf.message import Message

PARAMS = BlackboardValue("params")
"""The parameters inside a registered tree (untyped: ``PARAMS.object`` is ``params.object``)."""

FieldType: TypeAlias = str | type[Message]
Fields: TypeAlias = Mapping[str, FieldType] | Iterable[tuple[str, FieldType]]


class RegisterOptions(TypedDict, total=False):
    """The keywords of register_tree, which Executive and Solution pass on to
    TreeRegistry.register unchanged (its docstring says what each means)."""

    tree_id: str | None
    parameters: Fields | None
    results: Fields | None
    return_value: object
    description: str


def fields(declared: Fields | None) -> list[bt_pb2.TreeField]:
    """TreeFields from {name: type} (in order); "string[]" is a repeated string."""
    if declared is None:
        return []
    items = declared.items() if isinstance(declared, Mapping) else declared
    result = []
    for name, kind in items:
        if isinstance(kind, type) and issubclass(kind, Message):
            kind = kind.DESCRIPTOR.full_name
        if not isinstance(kind, str):
            raise TypeError(
                f"field {name!r}: a type is a name ('string', 'btexec.v1.Pose') or a message "
                f"class, not {type(kind).__name__}"
            )
        repeated = kind.endswith("[]")
        result.append(bt_pb2.TreeField(name=name, type=kind.removesuffix("[]"), repeated=repeated))
    return result


def signature(
    parameters: Fields | None = None,
    results: Fields | None = None,
    return_value: object = None,
    description: str = "",
) -> bt_pb2.TreeSignature:
    """A TreeSignature; `return_value` is CEL (a str or a BlackboardValue) over the tree's
    scope whose value becomes the Result (a map of result fields, or a key)."""
    return bt_pb2.TreeSignature(
        parameters=fields(parameters),
        results=fields(results),
        return_value_expression="" if return_value is None else str(return_value),
        description=description,
    )


class TreeRegistry:
    """The executive's TreeRegistry service on one channel."""

    def __init__(self, channel: grpc.Channel, timeout: float = 30.0) -> None:
        self._stub = tr_grpc.TreeRegistryStub(channel)
        self._timeout = timeout

    def _call(self, rpc: str, method: Callable[..., Any], request: object) -> Any:
        return unary(rpc, method, request, self._timeout)

    def register(
        self,
        tree: object,
        *,
        tree_id: str | None = None,
        parameters: Fields | None = None,
        results: Fields | None = None,
        return_value: object = None,
        description: str = "",
    ) -> tr_pb2.RegisteredTree:
        """Register (or replace) a tree under `tree_id` (else the tree's own id). A proto
        BehaviorTree is sent as is when no signature argument is given."""
        if isinstance(tree, bt_pb2.BehaviorTree):
            message = bt_pb2.BehaviorTree()
            message.CopyFrom(tree)
        else:
            message = as_tree(tree, "register_tree").proto()
        if tree_id is not None:
            message.tree_id = tree_id
        if parameters is not None or results is not None or return_value is not None:
            message.signature.CopyFrom(signature(parameters, results, return_value, description))
        elif description:
            message.signature.description = description
        check_request(message, "register_tree")
        registered: tr_pb2.RegisteredTree = self._call(
            f"RegisterTree {message.tree_id}",
            self._stub.RegisterTree,
            tr_pb2.RegisterTreeRequest(tree=message),
        )
        return registered

    def list(self) -> list[tr_pb2.RegisteredTree]:
        response = self._call("ListTrees", self._stub.ListTrees, tr_pb2.ListTreesRequest())
        return list(response.trees)

    def get(self, tree_id: str) -> tr_pb2.RegisteredTree:
        found: tr_pb2.RegisteredTree = self._call(
            f"GetTree {tree_id}", self._stub.GetTree, tr_pb2.GetTreeRequest(id=tree_id)
        )
        return found

    def delete(self, tree_id: str) -> None:
        self._call(
            f"DeleteTree {tree_id}", self._stub.DeleteTree, tr_pb2.DeleteTreeRequest(id=tree_id)
        )


def listed_trees(channel: grpc.Channel, timeout: float) -> list[tr_pb2.RegisteredTree]:
    """The registered trees for the skills catalog; none from an executive without the
    TreeRegistry (older) or for a token that may not list them."""
    stub = tr_grpc.TreeRegistryStub(channel)
    try:
        return list(stub.ListTrees(tr_pb2.ListTreesRequest(), timeout=timeout).trees)
    except grpc.RpcError as error:
        if error.code() in (grpc.StatusCode.UNIMPLEMENTED, grpc.StatusCode.PERMISSION_DENIED):
            return []
        raise rejected("ListTrees", error) from None

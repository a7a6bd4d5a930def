"""Ids of trees and nodes, given when a tree proto is built.

Node ids are unique and non-zero within one tree; a SubTree and a subtree
condition are trees of their own, each with its own tree_id and id space.
Ids are given per occurrence, so one Python node may appear in several places.
Ids a user set on a node are kept; the others are numbered 1, 2, 3, ... around them.
"""

from __future__ import annotations

import re
import uuid
from collections.abc import Iterator

from btexec.v1 import behavior_tree_pb2 as bt_pb2

_TREE_ID = re.compile(r"[a-zA-Z0-9][a-zA-Z0-9_-]*\Z")
MAX_NODE_ID = 2**32 - 1


def check_tree_id(tree_id: str) -> str:
    if not isinstance(tree_id, str) or not _TREE_ID.match(tree_id):
        raise ValueError(f"tree_id {tree_id!r} must match [a-zA-Z0-9][a-zA-Z0-9_-]*")
    return tree_id


def check_node_id(node_id: int | None) -> int | None:
    if node_id is None:
        return None
    if isinstance(node_id, bool) or not isinstance(node_id, int) or not 0 < node_id <= MAX_NODE_ID:
        raise ValueError(f"node_id {node_id!r} must be an int from 1 to {MAX_NODE_ID}")
    return node_id


class Build:
    """The state of building one proto: tree ids in use, and nodes being built (for cycles)."""

    def __init__(self) -> None:
        self._tree_ids: set[str] = set()
        self._active: list[object] = []
        self.node_depth = -1  # of the node being built: the root is 0, as the executive counts

    def tree_id(self, explicit: str | None) -> str:
        """The tree id for the next tree: the given one (once) or a generated one."""
        if explicit is not None:
            if explicit in self._tree_ids:
                raise ValueError(
                    f"tree_id {explicit!r} is used by two trees; a tree with a fixed tree_id "
                    "can appear only once (leave tree_id unset to reuse a tree)"
                )
            self._tree_ids.add(explicit)
            return explicit
        while True:
            generated = f"tree_{uuid.uuid4().hex[:16]}"
            if generated not in self._tree_ids:
                self._tree_ids.add(generated)
                return generated

    def enter(self, item: object, label: str) -> None:
        """Mark item as being built; an item inside itself is a cycle."""
        if any(active is item for active in self._active):
            raise ValueError(f"{label} contains itself")
        self._active.append(item)

    def leave(self) -> None:
        self._active.pop()


def same_tree_children(node: bt_pb2.Node) -> Iterator[bt_pb2.Node]:
    """The direct children of a node that share its id space (not subtrees or conditions)."""
    kind = node.WhichOneof("kind")
    if kind == "sequence":
        yield from node.sequence.children
    elif kind == "parallel":
        yield from node.parallel.children
    elif kind == "selector":
        yield from (branch.node for branch in node.selector.branches if branch.HasField("node"))
    elif kind == "fallback":
        yield from (attempt.node for attempt in node.fallback.tries if attempt.HasField("node"))
    elif kind == "retry":
        if node.retry.HasField("child"):
            yield node.retry.child
        if node.retry.HasField("recovery"):
            yield node.retry.recovery
    elif kind == "loop":
        if node.loop.HasField("do"):
            yield node.loop.do
    elif kind == "branch":
        if node.branch.HasField("then"):
            yield node.branch.then
        if node.branch.HasField("else"):
            yield getattr(node.branch, "else")


def _walk(root: bt_pb2.Node) -> Iterator[bt_pb2.Node]:
    stack = [root]
    while stack:
        node = stack.pop()
        yield node
        stack.extend(reversed(list(same_tree_children(node))))


def _label(node: bt_pb2.Node) -> str:
    kind = node.WhichOneof("kind") or "node"
    return f"{kind} {node.name!r}" if node.name else kind


def assign_node_ids(root: bt_pb2.Node, tree_label: str) -> None:
    """Give every node of root's tree without an id a unique non-zero one, in preorder."""
    nodes = list(_walk(root))
    owners: dict[int, bt_pb2.Node] = {}
    for node in nodes:
        if node.id:
            other = owners.get(node.id)
            if other is not None:
                raise ValueError(
                    f"node id {node.id} is used twice in {tree_label}: by {_label(other)} "
                    f"and by {_label(node)}"
                )
            owners[node.id] = node
    next_id = 1
    for node in nodes:
        if node.id:
            continue
        while next_id in owners:
            next_id += 1
        node.id = next_id
        owners[next_id] = node

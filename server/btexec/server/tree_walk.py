"""Every node of a tree message, in one fixed order, without building anything.

Two uses: counting a tree's nodes before compiling it (a tree over --max-nodes is refused
before any runtime node or path text exists, so a refusal leaves no memory behind), and
finding each node again in a fresh copy of the same tree (a compiled tree keeps its
runtime nodes in this order instead of holding a wrapper for every message). Iterative,
so any depth the protobuf decoder accepted is walked.
"""

from __future__ import annotations

from collections.abc import Iterator

from btexec.v1 import behavior_tree_pb2 as bt
from google.protobuf.message import Message

_Item = tuple[str, bt.Node | bt.Condition]


def walk_nodes(tree: bt.BehaviorTree) -> Iterator[tuple[str, bt.Node]]:
    """(tree_id, node) for every node, sub-trees and condition trees included."""
    stack: list[_Item] = []
    if tree.HasField("root"):
        stack.append((tree.tree_id, tree.root))
    while stack:
        tree_id, item = stack.pop()
        if isinstance(item, bt.Condition):
            _push_condition(stack, tree_id, item)
            continue
        node = item
        yield tree_id, node
        if node.HasField("decorators") and node.decorators.HasField("condition"):
            stack.append((tree_id, node.decorators.condition))
        _push_children(stack, tree_id, node)


def count_nodes(tree: bt.BehaviorTree, limit: int) -> int:
    """How many nodes, counting no further than limit + 1."""
    count = 0
    for _ in walk_nodes(tree):
        count += 1
        if count > limit:
            break
    return count


def _push_children(stack: list[_Item], tree_id: str, node: bt.Node) -> None:
    kind = node.WhichOneof("kind")
    if kind == "sequence":
        stack.extend((tree_id, child) for child in node.sequence.children)
    elif kind == "parallel":
        stack.extend((tree_id, child) for child in node.parallel.children)
    elif kind == "selector":
        for branch in node.selector.branches:
            _push_if(stack, tree_id, branch, "condition", "node")
    elif kind == "fallback":
        for attempt in node.fallback.tries:
            _push_if(stack, tree_id, attempt, "condition", "node")
    elif kind == "retry":
        _push_if(stack, tree_id, node.retry, "child", "recovery")
    elif kind == "loop":
        _push_if(stack, tree_id, node.loop, "while", "do")
    elif kind == "branch":
        _push_if(stack, tree_id, node.branch, "if", "then", "else")
    elif kind == "sub_tree" and node.sub_tree.HasField("tree"):
        sub = node.sub_tree.tree
        if sub.HasField("root"):
            stack.append((sub.tree_id, sub.root))


def _push_if(stack: list[_Item], tree_id: str, message: Message, *fields: str) -> None:
    for name in fields:
        if message.HasField(name):
            stack.append((tree_id, getattr(message, name)))


def _push_condition(stack: list[_Item], tree_id: str, condition: bt.Condition) -> None:
    kind = condition.WhichOneof("kind")
    if kind in ("all_of", "any_of"):
        stack.extend((tree_id, c) for c in getattr(condition, kind).conditions)
    elif kind == "not":
        stack.append((tree_id, getattr(condition, "not")))
    elif kind == "behavior_tree":
        sub = condition.behavior_tree
        if sub.HasField("root"):
            stack.append((sub.tree_id, sub.root))

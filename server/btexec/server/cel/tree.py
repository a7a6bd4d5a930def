"""The parse tree: compacting pass-through nodes, unwrapping, depth, token positions."""

from __future__ import annotations

from typing import Any

import lark
from btexec.server.cel.pacing import EVERY, paced, pause

Tree = lark.Tree[Any]  # children are Trees or Tokens; accessed as Any below


_PASS_THROUGH = frozenset(
    {"expr", "conditionalor", "conditionaland", "relation", "addition", "multiplication"}
    | {"unary", "member"}
)
# Parents whose celpy code looks at the exact shape of their children.
_KEEP_CHILDREN = frozenset({"fieldinits", "member_object"})


def _unwrap(node: Any) -> Any:
    while (
        isinstance(node, lark.Tree)
        and node.data in _PASS_THROUGH
        and len(node.children) == 1
        and isinstance(node.children[0], lark.Tree)
    ):
        node = node.children[0]
    return node


def _depth(root: Tree) -> int:
    deepest = 0
    stack: list[tuple[Tree, int]] = [(root, 1)]
    count = 0
    while stack:
        count += 1
        if count % EVERY == 0:
            pause()
        node, depth = stack.pop()
        deepest = max(deepest, depth)
        stack.extend((c, depth + 1) for c in node.children if isinstance(c, lark.Tree))
    return deepest


def _compact(root: Tree) -> Tree:
    """Drops single-child pass-through nodes (expr -> conditionalor -> ... -> member)."""
    for node in paced(list(root.iter_subtrees())):
        node.data = str(node.data)  # a plain str: lark's Token compares slowly
        if node.data in _KEEP_CHILDREN:
            continue
        node.children = [_unwrap(c) for c in node.children]
    unwrapped = _unwrap(root)
    return unwrapped if isinstance(unwrapped, lark.Tree) else root


def _where(token: Any) -> str:
    line, column = getattr(token, "line", None), getattr(token, "column", None)
    return f" at line {line}, column {column}" if line and column else ""

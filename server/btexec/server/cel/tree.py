"""The parse tree: compacting pass-through nodes, unwrapping, depth, token positions."""

from __future__ import annotations

from collections.abc import Iterator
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


def subtrees(root: Tree) -> Iterator[Tree]:
    """Every subtree of ``root`` (any order), pausing as it goes (``pacing.py``).

    Lark's ``iter_subtrees`` builds the whole list before the first item: ~20 ms of work in one
    piece for a 4 KB expression.
    """
    stack = [root]
    count = 0
    while stack:
        node = stack.pop()
        count += 1
        if count % EVERY == 0:
            pause()
        yield node
        stack.extend(c for c in node.children if isinstance(c, lark.Tree))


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
    for node in paced(list(subtrees(root))):  # the list first: this loop changes children
        node.data = str(node.data)  # a plain str: lark's Token compares slowly
        if node.data in _KEEP_CHILDREN:
            continue
        node.children = [_unwrap(c) for c in node.children]
    unwrapped = _unwrap(root)
    return unwrapped if isinstance(unwrapped, lark.Tree) else root


def _where(token: Any) -> str:
    line, column = getattr(token, "line", None), getattr(token, "column", None)
    return f" at line {line}, column {column}" if line and column else ""

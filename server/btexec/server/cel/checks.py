"""Static checks celpy leaves to run time: unknown functions and malformed macros."""

from __future__ import annotations

from typing import Any

import lark
from btexec.server.cel.errors import CelCompileError
from btexec.server.cel.functions import _FUNCTIONS
from btexec.server.cel.tree import Tree, _unwrap, _where, subtrees
from celpy.evaluation import base_functions

_MACROS = {"has", "dyn"}
_METHOD_MACROS = {"map": 2, "filter": 2, "all": 2, "exists": 2, "exists_one": 2, "reduce": 4}
_KNOWN_FUNCTIONS = frozenset(base_functions) | frozenset(_FUNCTIONS)


def _check(root: Tree) -> None:
    """Static checks celpy leaves to run time: function names, macro shapes."""
    for node in subtrees(root):
        if node.data in ("ident_arg", "dot_ident_arg"):
            token: Any = node.children[0]
            name = token.value
            if name == "has":
                args = node.children[1].children if len(node.children) > 1 else []
                if len(args) != 1 or getattr(_unwrap(args[0]), "data", None) != "member_dot":
                    raise CelCompileError(
                        f"has() takes one field selection such as has(msg.field){_where(token)}"
                    )
            elif name not in _MACROS and name not in _KNOWN_FUNCTIONS:
                raise CelCompileError(f"unknown function {name!r}{_where(token)}")
        elif node.data == "member_dot_arg":
            token = node.children[1]
            name = token.value
            args = node.children[2].children if len(node.children) > 2 else []
            if name in _METHOD_MACROS:
                wanted = _METHOD_MACROS[name]
                if len(args) != wanted:
                    raise CelCompileError(
                        f"{name}() takes {wanted} arguments, got {len(args)}{_where(token)}"
                        + (
                            " (two-variable comprehensions are not supported)"
                            if name in ("all", "exists", "exists_one") and len(args) == 3
                            else ""
                        )
                    )
                variable = _unwrap(args[0])
                if not (
                    isinstance(variable, lark.Tree)
                    and variable.data == "primary"
                    and variable.children[0].data == "ident"
                ):
                    raise CelCompileError(
                        f"the first argument of {name}() must be a variable name{_where(token)}"
                    )
            elif name not in _KNOWN_FUNCTIONS and name != "min":
                raise CelCompileError(f"unknown function {name!r}{_where(token)}")

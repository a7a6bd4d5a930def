"""Static checks celpy leaves to run time: unknown functions and malformed macros."""

from __future__ import annotations

from typing import Any

import lark
from btexec.server.cel.errors import CelCompileError
from btexec.server.cel.functions import _FUNCTIONS
from btexec.server.cel.tree import Tree, _unwrap, _where, subtrees
from btexec.server.cel.types import Names
from celpy.evaluation import base_functions

_MACROS = {"has", "dyn"}
# Macro -> the argument counts it takes (the first one or two are variable names).
_METHOD_MACROS: dict[str, tuple[int, ...]] = {
    "map": (2,),
    "filter": (2,),
    "all": (2, 3),
    "exists": (2, 3),
    "exists_one": (2, 3),
    "existsOne": (2, 3),
    "reduce": (4,),
    "transformList": (3, 4),
    "transformMap": (3, 4),
    "transformMapEntry": (3, 4),
}
_TWO_VARIABLE = frozenset({"transformList", "transformMap", "transformMapEntry"})
_QUANTIFIERS = frozenset({"all", "exists", "exists_one", "existsOne"})
_KNOWN_FUNCTIONS = frozenset(base_functions) | frozenset(_FUNCTIONS)


def _is_variable(tree: Any) -> bool:
    variable = _unwrap(tree)
    return bool(
        isinstance(variable, lark.Tree)
        and variable.data == "primary"
        and isinstance(variable.children[0], lark.Tree)
        and variable.children[0].data == "ident"
    )


def _enum(names: Names | None, node: Tree) -> bool:
    """Whether ``node`` calls an enum type (``pkg.Enum(2)``): a function name after all."""
    return names is not None and id(node) in names.enums


def _check(root: Tree, names: Names | None = None) -> None:
    """Static checks celpy leaves to run time: function names, macro shapes.

    An enum type's name is a function too (``pkg.Enum(2)``, ``pkg.Enum('NAME')``)."""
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
            elif name not in _MACROS and name not in _KNOWN_FUNCTIONS and not _enum(names, node):
                raise CelCompileError(f"unknown function {name!r}{_where(token)}")
        elif node.data == "member_dot_arg":
            token = node.children[1]
            name = token.value
            args = node.children[2].children if len(node.children) > 2 else []
            if name in _METHOD_MACROS:
                wanted = _METHOD_MACROS[name]
                if len(args) not in wanted:
                    counts = " or ".join(str(n) for n in wanted)
                    raise CelCompileError(
                        f"{name}() takes {counts} arguments, got {len(args)}{_where(token)}"
                    )
                two = name in _TWO_VARIABLE or (name in _QUANTIFIERS and len(args) == 3)
                for position in (0, 1) if two else (0,):
                    if not _is_variable(args[position]):
                        which = "first" if position == 0 else "second"
                        raise CelCompileError(
                            f"the {which} argument of {name}() must be a variable name"
                            f"{_where(token)}"
                        )
                if two and str(_unwrap(args[0]).children[0].children[0]) == str(
                    _unwrap(args[1]).children[0].children[0]
                ):
                    raise CelCompileError(
                        f"the two variables of {name}() must differ{_where(token)}"
                    )
            elif name not in _KNOWN_FUNCTIONS and name != "min" and not _enum(names, node):
                raise CelCompileError(f"unknown function {name!r}{_where(token)}")

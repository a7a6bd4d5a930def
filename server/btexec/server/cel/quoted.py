"""Backtick-quoted field names (``m.`content-type```, ``Msg{`in`: true}``), which celpy's
grammar lacks.

CEL allows a quoted name where a field name goes: after ``.`` and before ``:`` in a message
literal. It names map keys that are not identifiers and fields named like reserved words or
extensions (``msg.`pkg.ext```). Before parsing, each quoted name becomes a placeholder
identifier (string literals and comments are skipped, so a backtick inside one stays); after
parsing, the placeholder tokens get the real names back, and a quoted name anywhere else is an
error.
"""

from __future__ import annotations

import re
from typing import Any

import lark
from btexec.server.cel.errors import CelCompileError
from btexec.server.cel.tree import Tree, subtrees

_PREFIX = "__btexec_quoted_"
_NAME = re.compile(r"[A-Za-z0-9_./\- ]+")
_STRING_START = re.compile(r"""([rRbB]{0,2})('''|\"\"\"|'|")""")


def unquote(text: str) -> tuple[str, dict[str, str]]:
    """``text`` with each quoted name replaced by a placeholder, and placeholder -> name."""
    if "`" not in text:
        return text, {}
    names: dict[str, str] = {}
    out: list[str] = []
    position = 0
    length = len(text)
    while position < length:
        char = text[position]
        if char == "`":
            end = text.find("`", position + 1)
            name = text[position + 1 : end] if end > 0 else ""
            if end < 0 or not _NAME.fullmatch(name):
                raise CelCompileError(
                    f"syntax error at offset {position}: a quoted name is `letters, digits,"
                    " _ . - / or spaces`"
                )
            placeholder = f"{_PREFIX}{len(names)}"
            names[placeholder] = name
            out.append(placeholder)
            position = end + 1
            continue
        if text.startswith("//", position):  # a comment runs to the end of its line
            end = text.find("\n", position)
            end = length if end < 0 else end
            out.append(text[position:end])
            position = end
            continue
        start = _STRING_START.match(text, position)
        if start is not None and (position == 0 or not _is_word(text[position - 1])):
            end = _string_end(text, start.end(), start.group(2), "r" in start.group(1).lower())
            out.append(text[position:end])
            position = end
            continue
        out.append(char)
        position += 1
    return "".join(out), names


def _is_word(char: str) -> bool:
    return char.isalnum() or char == "_"


def _string_end(text: str, position: int, quote: str, raw: bool) -> int:
    """Where the string literal whose body starts at ``position`` ends (past its quote)."""
    while position < len(text):
        if not raw and text[position] == "\\":
            position += 2
            continue
        if text.startswith(quote, position):
            return position + len(quote)
        position += 1
    return len(text)  # unterminated: the parser says so


def restore(root: Tree, names: dict[str, str]) -> None:
    """Puts the quoted names back where field names go; anywhere else is an error."""
    for node in subtrees(root):
        for index, child in enumerate(node.children):
            if not isinstance(child, lark.Token) or child.value not in names:
                continue
            allowed = (node.data == "member_dot" and index == 1) or (
                node.data == "fieldinits" and index % 2 == 0
            )
            if not allowed:
                name = names[child.value]
                raise CelCompileError(
                    f"quoted name `{name}` at line {child.line}: only a field name (after '.'"
                    " or in a message literal) may be quoted"
                )
            token: Any = child.update(value=names[child.value])
            node.children[index] = token

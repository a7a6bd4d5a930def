"""Literals pre-built at compile time; string and bytes literals decode every CEL escape."""

from __future__ import annotations

import re
from typing import Any

from btexec.server.cel.errors import CelCompileError
from btexec.server.cel.evaluator import _Evaluator
from btexec.server.cel.tree import Tree, _where, subtrees
from celpy import celtypes
from celpy.evaluation import (
    Activation,
    CELEvalError,
    Evaluator,
)

_ESCAPE = re.compile(
    r"""\\(?:([abfnrtv\\?"'`])|[xX]([0-9a-fA-F]{2})|u([0-9a-fA-F]{4})|U([0-9a-fA-F]{8})"""
    r"|([0-3][0-7]{2}))"
)
_SIMPLE_ESCAPES = {
    "a": "\a",
    "b": "\b",
    "f": "\f",
    "n": "\n",
    "r": "\r",
    "t": "\t",
    "v": "\v",
    "\\": "\\",
    "?": "?",
    '"': '"',
    "'": "'",
    "`": "`",
}


def _decode_text(text: str) -> Any:
    """A CEL string or bytes literal (celpy 0.5.0 drops newlines in ''''''' strings and misses
    \\X, \\? and \\` escapes)."""
    start = 0
    is_bytes = raw = False
    while text[start] in "bBrR":
        is_bytes = is_bytes or text[start] in "bB"
        raw = raw or text[start] in "rR"
        start += 1
    quote = 3 if text[start : start + 3] in ('"""', "'''") else 1
    body = text[start + quote : len(text) - quote]
    if raw:
        return celtypes.BytesType(body.encode()) if is_bytes else celtypes.StringType(body)
    pieces: list[str] = []
    data = bytearray()
    position = 0
    while True:
        slash = body.find("\\", position)
        plain = body[position:] if slash < 0 else body[position:slash]
        if is_bytes:
            data += plain.encode()
        else:
            pieces.append(plain)
        if slash < 0:
            break
        match = _ESCAPE.match(body, slash)
        if match is None:
            raise ValueError(f"invalid escape {body[slash : slash + 2]!r}")
        simple, hex2, hex4, hex8, octal = match.groups()
        if simple:
            code = ord(_SIMPLE_ESCAPES[simple])
        elif hex2 or octal:
            code = int(hex2, 16) if hex2 else int(octal, 8)
        else:
            if is_bytes:
                raise ValueError("\\u and \\U escapes are not allowed in bytes")
            code = int(hex4 or hex8, 16)
            if 0xD800 <= code <= 0xDFFF or code > 0x10FFFF:
                raise ValueError(f"invalid code point {match.group()!r}")
        if is_bytes:
            if simple:
                data += chr(code).encode()
            else:
                data.append(code)
        else:
            pieces.append(chr(code))
        position = match.end()
    return celtypes.BytesType(bytes(data)) if is_bytes else celtypes.StringType("".join(pieces))


_TEXT_LITERALS = frozenset({"STRING_LIT", "MLSTRING_LIT", "BYTES_LIT"})


def _literals(root: Tree) -> dict[int, Any]:
    """Pre-builds every literal (celpy re-parses '0.75' on every evaluation otherwise)."""
    maker = _Evaluator(root, Activation.__new__(Activation), {})
    values: dict[int, Any] = {}
    for node in subtrees(root):
        if node.data == "literal":
            token: Any = node.children[0]
            if token.type in _TEXT_LITERALS:
                try:
                    values[id(node)] = _decode_text(token.value)
                except ValueError as ex:
                    raise CelCompileError(f"invalid literal{_where(token)}: {ex}") from None
                continue
            value = Evaluator.literal(maker, node)
            if isinstance(value, CELEvalError):
                token = node.children[0]
                raise CelCompileError(
                    f"invalid literal {str(token)[:40]!r}{_where(token)}: {value.args[0]}"
                )
            values[id(node)] = value
    return values

"""The names CEL keeps for itself, which no blackboard key may take (blackboard.proto).

Part of the API package because two sides apply the same rule: the client refuses such a key
before it sends it (btexec.client.blackboard_value), and the executive's CEL engine never reads
a bare reserved word as a key (btexec.server.cel.parsing). Keeping the list here lets the
interpreter stay independent of the client distribution.
"""

from __future__ import annotations

# The CEL spec's reserved words (language definition, "Syntax"): literals, operators and words
# kept for future use; none can name a variable.
CEL_RESERVED = frozenset(
    [
        "true",
        "false",
        "null",
        "in",
        "as",
        "break",
        "const",
        "continue",
        "else",
        "for",
        "function",
        "if",
        "import",
        "let",
        "loop",
        "package",
        "namespace",
        "return",
        "var",
        "void",
        "while",
    ]
)

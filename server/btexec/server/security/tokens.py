"""The token file: `ROLE PRINCIPAL SHA256HEX` per line, `#` comments.

The parser lives in the SDK (btexec.skills.tokens) since the standalone world checks tokens
too and depends on the SDK only; this module keeps the executive's import path.
"""

from __future__ import annotations

from btexec.skills.tokens import (
    ROLES,
    Principal,
    TokenFileError,
    TokenTable,
    load_tokens,
    parse_tokens,
    read_token,
    token_digest,
)

__all__ = [
    "ROLES",
    "Principal",
    "TokenFileError",
    "TokenTable",
    "load_tokens",
    "parse_tokens",
    "read_token",
    "token_digest",
]

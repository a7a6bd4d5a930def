"""The token file: `ROLE PRINCIPAL SHA256HEX` per line, `#` comments.

Only hashes are kept, on disk and in memory: a leaked file or heap dump gives no token. A
presented token is hashed and compared with every entry in constant time
(`hmac.compare_digest`, no early exit), so timing tells nothing about which entry is close.
"""

from __future__ import annotations

import hashlib
import hmac
import string
from dataclasses import dataclass
from pathlib import Path

ROLES = ("viewer", "operator", "admin")  # each includes the rights of those before it
_HEX = set(string.hexdigits)


class TokenFileError(ValueError):
    """The token file is unusable; the message names the file and line (never a token)."""


@dataclass(frozen=True)
class Principal:
    """Who is calling, as the token file names them."""

    name: str
    role: str

    def has(self, role: str) -> bool:
        """True when this principal's role includes `role`."""
        return ROLES.index(self.role) >= ROLES.index(role)


def token_digest(token: str) -> str:
    """The hex SHA-256 of a token: what the token file stores."""
    return hashlib.sha256(token.encode()).hexdigest()


@dataclass(frozen=True)
class _Entry:
    principal: Principal
    digest: bytes


class TokenTable:
    """The principals of one token file."""

    def __init__(self, entries: list[_Entry], path: str = "") -> None:
        self._entries = entries
        self.path = path

    def __len__(self) -> int:
        return len(self._entries)

    def lookup(self, token: str) -> Principal | None:
        """The principal whose hash matches `token`, or None; every entry is compared."""
        digest = hashlib.sha256(token.encode()).digest()
        found: Principal | None = None
        for entry in self._entries:
            if hmac.compare_digest(digest, entry.digest):
                found = entry.principal
        return found


def parse_tokens(text: str, path: str = "<tokens>") -> TokenTable:
    """A TokenTable from the file's text; TokenFileError naming `path:line` otherwise."""
    entries: list[_Entry] = []
    seen: set[bytes] = set()
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        where = f"{path}:{number}"
        fields = line.split()
        if len(fields) != 3:
            raise TokenFileError(
                f"{where}: expected ROLE PRINCIPAL SHA256HEX, got {len(fields)} fields"
            )
        role, name, digest = fields
        if role not in ROLES:
            raise TokenFileError(f"{where}: unknown role {role[:40]!r} (one of {', '.join(ROLES)})")
        if len(digest) != 64 or not set(digest) <= _HEX:
            # Not quoted: a mistaken raw token must not end up in a log.
            raise TokenFileError(
                f"{where}: the third field must be 64 hex digits, the SHA-256 of the token "
                "(never the token itself; `btexec dev-certs` writes such a file)"
            )
        value = bytes.fromhex(digest)
        if value in seen:
            raise TokenFileError(f"{where}: the same token hash appears twice")
        seen.add(value)
        entries.append(_Entry(Principal(name, role), value))
    return TokenTable(entries, path)


def load_tokens(path: str) -> TokenTable:
    """The token file at `path`; TokenFileError when missing, unreadable or malformed."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        reason = getattr(error, "strerror", None) or str(error)
        raise TokenFileError(f"--tokens {path}: cannot read: {reason}") from None
    return parse_tokens(text, path)


def read_token(path: str, flag: str) -> str:
    """A token kept in a file (its first non-comment line), e.g. the one the executive
    presents to skill servers; TokenFileError naming the flag and file, never the content."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        reason = getattr(error, "strerror", None) or str(error)
        raise TokenFileError(f"{flag} {path}: cannot read: {reason}") from None
    lines = [line.strip() for line in text.splitlines()]
    token = next((line for line in lines if line and not line.startswith("#")), "")
    if not token or any(c.isspace() for c in token):
        raise TokenFileError(f"{flag} {path}: expected one token on its first line")
    return token

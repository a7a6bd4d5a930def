"""Quoting input in error messages, and a bound on a whole message.

An error that quotes a 1 MB name in full does not reach its caller: gRPC refuses
status details over its metadata limit, and the caller gets RESOURCE_EXHAUSTED
"metadata size exceeds hard limit" instead of the answer. Every server quotes
input through `quote`, which keeps at most QUOTED characters; `bounded` is the
safety net for a whole message (used by the request-decoding interceptor).
"""

from __future__ import annotations

QUOTED = 200
"""Characters of any input an error message quotes."""

LONGEST_DETAILS = 1000
"""Characters of a status message past which `bounded` elides its middle."""


def quote(text: object, limit: int = QUOTED) -> str:
    """`'text'` (repr-quoted: one line, escapes shown); longer input is cut at `limit` with
    its length, e.g. `'xxx…' (1,048,576 characters)`."""
    value = str(text)
    if len(value) <= limit:
        return repr(value)
    return f"{value[:limit]!r}… ({len(value):,} characters)"


def bounded(details: str, longest: int = LONGEST_DETAILS) -> str:
    """The message, with its middle elided when it is longer than `longest` characters."""
    if len(details) <= longest:
        return details
    head = details[: QUOTED + 20]
    tail = details[-(QUOTED // 2) :]
    return f"{head}… ({len(details) - len(head) - len(tail):,} characters elided) …{tail}"

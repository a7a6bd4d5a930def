"""How long a name, id or key in a request may be: one limit, checked before any lookup.

Operation names, blackboard keys, skill ids, tree ids and page tokens are short
(an operation id is 32 characters). A longer one is a mistake or an attack, and
looking it up only to quote it back in a NOT_FOUND made a 1 MB name overflow
gRPC's metadata limit (RESOURCE_EXHAUSTED instead of the answer).
"""

from __future__ import annotations

MAX_NAME_CHARS = 200


def too_long(value: str, field: str, limit: int = MAX_NAME_CHARS) -> str | None:
    """The error text when `value` is longer than `limit`, else None."""
    if len(value) <= limit:
        return None
    return f"{field} is {len(value):,} characters; the limit is {limit}"

"""Owned operations: an operator controls only what its own token created; admin any.

The role table (roles.py) already keeps viewers from every write; this is the second
check, made by the services once they know the operation (live or from the record):
Start, Cancel, Suspend, Resume, Delete and blackboard writes. Reads stay open to every
role. With tokens off there is no principal, and everything is allowed as before.
"""

from __future__ import annotations

from typing import Any, NoReturn

import grpc
from btexec.server.security.interceptor import current_principal
from btexec.server.security.roles import ADMIN
from btexec.server.security.tokens import Principal


def caller() -> Principal | None:
    """The principal of the current call; None when tokens are off."""
    return current_principal.get()


def creator_name() -> str:
    """What a new operation records as its creator: the caller, '' when tokens are off."""
    principal = caller()
    return principal.name if principal is not None else ""


def refusal(ident: str, creator: str) -> str | None:
    """Why the caller may not control operations/`ident` created by `creator`; None if it may."""
    principal = caller()
    if principal is None or principal.has(ADMIN) or principal.name == creator:
        return None
    owner = f"belongs to {creator}" if creator else "was created without a token (no owner)"
    return (
        f"operations/{ident} {owner}; {principal.role} {principal.name} may control only its "
        "own (admin may control any)"
    )


async def require_owner(
    context: grpc.aio.ServicerContext[Any, Any], ident: str, creator: str
) -> None:
    """PERMISSION_DENIED naming the owner rule unless the caller may control the operation."""
    reason = refusal(ident, creator)
    if reason is not None:
        await _deny(context, reason)


async def _deny(context: grpc.aio.ServicerContext[Any, Any], reason: str) -> NoReturn:
    await context.abort(grpc.StatusCode.PERMISSION_DENIED, reason)
    raise AssertionError("unreachable")

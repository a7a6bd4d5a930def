"""Owned operations: an operator controls only what its own token created; admin any.

The role table (roles.py) already keeps viewers from every write; this is the second
check, made by the services once they know the operation (live or from the record):
Start, Cancel, Suspend, Resume, Delete and blackboard writes. Reads stay open to every
role. With tokens off there is no principal, and everything is allowed as before.
"""

from __future__ import annotations

from typing import Any

import grpc
from btexec.server.names import too_long
from btexec.server.operations import ErrorKind, OperationError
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


def check_owner(ident: str, creator: str) -> None:
    """OperationError(DENIED: PERMISSION_DENIED) naming the owner rule unless the caller may
    control operations/`ident`."""
    reason = refusal(ident, creator)
    if reason is not None:
        raise OperationError(ErrorKind.DENIED, reason)


async def require_owner(
    context: grpc.aio.ServicerContext[Any, Any], ident: str, creator: str
) -> None:
    """check_owner for a handler (the services' `translated` turns it into the status)."""
    check_owner(ident, creator)


def listed_creator(creator: str, mine: bool) -> str | None:
    """ListOperations' creator filter: None for everyone's, the caller's own with `mine`."""
    problem = too_long(creator, "creator")
    if problem is not None:
        raise OperationError(ErrorKind.INVALID, problem)
    wanted = creator or None
    if mine:
        own = creator_name()
        if wanted is not None and wanted != own:
            raise OperationError(
                ErrorKind.INVALID,
                f"creator '{wanted}' and mine (the caller, '{own}') disagree: give one",
            )
        wanted = own
    return wanted

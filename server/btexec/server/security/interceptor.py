"""The executive's gate: `authorization: Bearer TOKEN` checked on every call but health.

The check itself is the SDK's TokenGate (btexec.skills.tokens, shared with the standalone
world) with the executive's role table (roles.py). A missing or unknown token gets
UNAUTHENTICATED; a role too small gets PERMISSION_DENIED naming the role needed. The
caller's Principal is put in `current_principal` for the handler (same task: grpc.aio runs
the interceptor and the handler in one task). Tokens are never logged.
"""

from __future__ import annotations

import contextvars

from btexec.server.security.roles import role_for
from btexec.skills.tokens import Principal, TokenGate, TokenTable

current_principal: contextvars.ContextVar[Principal | None] = contextvars.ContextVar(
    "btexec_principal", default=None
)
# Who the call's token says it is, refused or not, for the audit (security/audit.py):
# (name, role); ("unauthenticated", "") for a missing or unknown token; ("", "") without
# tokens. Never the token.
caller_identity: contextvars.ContextVar[tuple[str, str]] = contextvars.ContextVar(
    "btexec_caller", default=("", "")
)
UNAUTHENTICATED = "unauthenticated"


class TokenAuthenticator(TokenGate):
    """Checks each call's token against the table, which `replace` swaps (SIGHUP)."""

    def __init__(self, table: TokenTable) -> None:
        super().__init__(table, role_for)

    def identified(self, principal: Principal | None) -> None:
        if principal is None:
            caller_identity.set((UNAUTHENTICATED, ""))
        else:
            caller_identity.set((principal.name, principal.role))

    def admitted(self, principal: Principal) -> None:
        current_principal.set(principal)

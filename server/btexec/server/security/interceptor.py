"""The executive's gate: `authorization: Bearer TOKEN` checked on every call but health.

A missing or unknown token gets UNAUTHENTICATED; a role too small gets PERMISSION_DENIED
naming the role needed (roles.py). The caller's Principal is put in `current_principal`
for the handler (same task: grpc.aio runs the interceptor and the handler in one task).
Tokens are never logged: a refusal logs the method and the principal's name only.
"""

from __future__ import annotations

import contextvars
import logging
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING, Any, TypeVar, cast

import grpc
from btexec.server.security.roles import OPEN, role_for
from btexec.server.security.tokens import Principal, TokenTable

log = logging.getLogger(__name__)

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

_BEARER = "bearer "
Req = TypeVar("Req")
Resp = TypeVar("Resp")
if TYPE_CHECKING:  # grpc's classes are generic only in the stubs
    Handler = grpc.RpcMethodHandler[Req, Resp]


def _token(metadata: Any) -> str:
    """The bearer token in the call's metadata, '' when there is none."""
    for key, value in metadata or ():
        if key == "authorization" and isinstance(value, str):
            if value[: len(_BEARER)].lower() == _BEARER:
                return value[len(_BEARER) :].strip()
            return ""
    return ""


def _refusal(
    handler: Handler[Req, Resp] | None, code: grpc.StatusCode, details: str
) -> Handler[Req, Resp]:
    """A handler of the same kind as `handler` that only refuses the call."""

    async def refuse(request: Any, context: grpc.aio.ServicerContext[Any, Any]) -> None:
        await context.abort(code, details)

    request_streaming = handler is not None and handler.request_streaming
    response_streaming = handler is not None and handler.response_streaming
    make: Any = grpc.unary_unary_rpc_method_handler
    if request_streaming and response_streaming:
        make = grpc.stream_stream_rpc_method_handler
    elif request_streaming:
        make = grpc.stream_unary_rpc_method_handler
    elif response_streaming:
        make = grpc.unary_stream_rpc_method_handler
    return cast("Handler[Req, Resp]", make(refuse))


class TokenAuthenticator(grpc.aio.ServerInterceptor):
    """Checks each call's token against the table, which `replace` swaps (SIGHUP)."""

    def __init__(self, table: TokenTable) -> None:
        self._table = table

    def replace(self, table: TokenTable) -> None:
        self._table = table

    async def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], Awaitable[Handler[Req, Resp] | None]],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> Handler[Req, Resp] | None:
        method = handler_call_details.method
        needed = role_for(method)
        if needed == OPEN:
            return await continuation(handler_call_details)
        token = _token(handler_call_details.invocation_metadata)
        principal = self._table.lookup(token) if token else None
        if principal is None:
            caller_identity.set((UNAUTHENTICATED, ""))
            log.info("refused %s: %s token", method, "unknown" if token else "no")
            handler = await continuation(handler_call_details)
            return _refusal(
                handler,
                grpc.StatusCode.UNAUTHENTICATED,
                "a valid token is required: send 'authorization: Bearer TOKEN'"
                if not token
                else "the token is not valid (unknown, or revoked)",
            )
        caller_identity.set((principal.name, principal.role))
        handler = await continuation(handler_call_details)
        if not principal.has(needed):
            log.info(
                "refused %s to %s (%s): needs %s", method, principal.name, principal.role, needed
            )
            return _refusal(
                handler,
                grpc.StatusCode.PERMISSION_DENIED,
                f"{method.rsplit('/', 1)[-1]} needs the {needed} role; "
                f"{principal.name} is {principal.role}",
            )
        current_principal.set(principal)
        return handler

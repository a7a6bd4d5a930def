"""/api/session, /api/login, /api/logout: the browser's token, kept in an HttpOnly cookie
and sent with every executive call, and the role (viewer or operator) the executive gives it."""

from __future__ import annotations

import grpc
from btexec.server.web.context import SESSION_COOKIE, context_of, gateway_of, token_of
from btexec.server.web.gateway import CALL_TIMEOUT, token_metadata
from btexec.server.web.replies import error, rpc_error
from btexec.v1 import executive_pb2
from starlette.requests import Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Route


async def _role_of(request: Request, token: str) -> str:
    """'viewer' when the executive refuses this token any control, else 'operator'.

    Asked once per token (the answer is kept): StartOperation on an operation that cannot
    exist is refused PERMISSION_DENIED for a viewer before any lookup, NOT_FOUND otherwise.
    """
    roles = context_of(request).roles
    if token not in roles:
        try:
            await gateway_of(request).executive.StartOperation(
                executive_pb2.StartOperationRequest(name="operations/-"),
                metadata=token_metadata(token),
                timeout=CALL_TIMEOUT,
            )
            roles[token] = "operator"
        except grpc.RpcError as failure:
            denied = failure.code() == grpc.StatusCode.PERMISSION_DENIED
            roles[token] = "viewer" if denied else "operator"
    return roles[token]


async def _check_token(request: Request, token: str | None) -> None:
    """The cheapest call the token must be allowed (grpc.RpcError when it is not)."""
    await gateway_of(request).executive.ListOperations(
        executive_pb2.ListOperationsRequest(page_size=1),
        metadata=token_metadata(token),
        timeout=CALL_TIMEOUT,
    )


async def session(request: Request) -> Response:
    """Whether the executive takes this browser's calls, and whether it may control."""
    token = token_of(request)
    try:
        await _check_token(request, request.cookies.get(SESSION_COOKIE))
    except grpc.RpcError as failure:
        if failure.code() == grpc.StatusCode.UNAUTHENTICATED:
            return JSONResponse({"signed_in": False, "needs_token": True})
        return rpc_error(failure)
    return JSONResponse(
        {
            "signed_in": True,
            "token": bool(token),
            "role": await _role_of(request, token),
            "executive": gateway_of(request).address,
        }
    )


async def login(request: Request) -> Response:
    try:
        body = await request.json()
    except ValueError:
        return error(400, 'the request body must be JSON: {"token": "..."}')
    token = str(body.get("token") or "").strip() if isinstance(body, dict) else ""
    if not token:
        return error(400, "a token is required")
    try:
        await _check_token(request, token)
    except grpc.RpcError as failure:
        return rpc_error(failure)
    answer = JSONResponse({"signed_in": True})
    answer.set_cookie(SESSION_COOKIE, token, httponly=True, samesite="strict")
    return answer


async def logout(request: Request) -> Response:
    answer = JSONResponse({"signed_in": False})
    answer.delete_cookie(SESSION_COOKIE)
    return answer


def routes() -> list[Route]:
    return [
        Route("/api/session", session),
        Route("/api/login", login, methods=["POST"]),
        Route("/api/logout", logout, methods=["POST"]),
    ]

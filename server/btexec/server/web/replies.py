"""How the web views answer over HTTP: JSON errors (a gRPC status mapped to its HTTP code),
the static pages, and Server-Sent Event streams. Shared by the executive's view (app.py) and
the fleet page (fleet.py), so both answer the same way."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator, Awaitable, Callable
from importlib import resources
from pathlib import Path
from typing import Any, ParamSpec

import grpc
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response, StreamingResponse

STATIC = Path(str(resources.files("btexec.server.web") / "static"))
# How often a listing stream asks for its listing; a change appears within it.
LIST_POLL = 0.5
# The browser's reconnect delay after a dropped stream (SSE `retry:`), in ms.
RETRY_MS = 500

_HTTP_OF = {
    grpc.StatusCode.INVALID_ARGUMENT: 400,
    grpc.StatusCode.FAILED_PRECONDITION: 409,
    grpc.StatusCode.NOT_FOUND: 404,
    grpc.StatusCode.UNAUTHENTICATED: 401,
    grpc.StatusCode.PERMISSION_DENIED: 403,
    grpc.StatusCode.RESOURCE_EXHAUSTED: 429,
    grpc.StatusCode.UNAVAILABLE: 502,
    grpc.StatusCode.DEADLINE_EXCEEDED: 504,
}

Endpoint = Callable[[Request], Awaitable[Response]]
P = ParamSpec("P")


def error(status: int, message: str, code: str = "") -> JSONResponse:
    """The one error shape every page reads: {"error": what is wrong, "code": gRPC's name}."""
    return JSONResponse({"error": message, "code": code}, status_code=status)


def rpc_error(failure: grpc.RpcError) -> JSONResponse:
    code = failure.code() if hasattr(failure, "code") else grpc.StatusCode.UNKNOWN
    details = (failure.details() if hasattr(failure, "details") else None) or str(failure)
    return error(_HTTP_OF.get(code, 500), details, code.name)


def answers_rpc_errors(
    endpoint: Callable[P, Awaitable[Response]],
) -> Callable[P, Awaitable[Response]]:
    """An endpoint whose executive call fails answers the call's status as JSON, not a 500."""

    async def run(*args: P.args, **kwargs: P.kwargs) -> Response:
        try:
            return await endpoint(*args, **kwargs)
        except grpc.RpcError as failure:
            return rpc_error(failure)

    return run


def page(file: str) -> Endpoint:
    """A static HTML page, revalidated on every load (a new build shows at once)."""

    async def serve(request: Request) -> Response:
        return FileResponse(STATIC / file, headers={"Cache-Control": "no-cache"})

    return serve


def sse(data: Any, event: str = "", event_id: int | None = None) -> str:
    """One SSE message; `event_id` becomes the browser's Last-Event-ID on a reconnect."""
    head = f"event: {event}\n" if event else ""
    if event_id is not None:
        head += f"id: {event_id}\n"
    return f"{head}data: {json.dumps(data, separators=(',', ':'))}\n\n"


def stream(body: AsyncIterator[str]) -> StreamingResponse:
    """An SSE response no proxy buffers or caches."""
    return StreamingResponse(
        body,
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


def polled_stream(listing: Callable[[], Awaitable[str]]) -> StreamingResponse:
    """An SSE stream of `listing` (JSON text) every LIST_POLL, sent only when it changed."""

    async def body() -> AsyncIterator[str]:
        yield f"retry: {RETRY_MS}\n\n"
        last = ""
        while True:
            text = await listing()
            if text != last:
                last = text
                yield f"data: {text}\n\n"
            await asyncio.sleep(LIST_POLL)

    return stream(body())

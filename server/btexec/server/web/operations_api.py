"""/api/operations: the listing (and its stream), one operation's detail and summary, its
event stream, its blackboard and its controls, each a thin translation of one executive call.

An operation's event stream maps SSE ids onto the events' sequence numbers: the browser
sends the last id it saw as `Last-Event-ID` when it reconnects, and that becomes
`after_sequence`, so a reconnect (even to a restarted web process) resumes exactly where it
stopped. The events come from WatchOperationBatches, or WatchOperation from an executive
without it (web/watching.py); the browser gets one SSE message per event either way.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from typing import Any

import grpc
from btexec.server.web import views
from btexec.server.web.context import gateway_of, get_operation, metadata_of, operation_name
from btexec.server.web.gateway import CALL_TIMEOUT
from btexec.server.web.replies import (
    RETRY_MS,
    Endpoint,
    answers_rpc_errors,
    error,
    polled_stream,
    sse,
    stream,
)
from btexec.v1 import blackboard_pb2, executive_pb2
from starlette.requests import Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Route

States = list[executive_pb2.OperationState.ValueType]
# The API's state names (views.operation_state) -> the proto's values.
STATES: dict[str, executive_pb2.OperationState.ValueType] = {
    views.operation_state(v): v for v in executive_pb2.OperationState.values() if v != 0
}
# The resume buttons: Resume keeps the mode, Continue leaves step-wise mode, Step and Next step.
RESUME_MODES = {
    "resume": executive_pb2.RESUME_MODE_UNSPECIFIED,
    "continue": executive_pb2.RESUME_MODE_CONTINUE,
    "step": executive_pb2.RESUME_MODE_STEP,
    "next": executive_pb2.RESUME_MODE_NEXT,
}
# The most operations a listing reads (newest first once sorted).
LIST_LIMIT = 1000


async def list_operations(request: Request, states: States) -> list[views.Json]:
    """Every operation in `states` (all when empty), newest first, up to LIST_LIMIT."""
    found: list[views.Json] = []
    token = ""
    while True:
        answer = await gateway_of(request).executive.ListOperations(
            executive_pb2.ListOperationsRequest(states=states, page_size=200, page_token=token),
            metadata=metadata_of(request),
            timeout=CALL_TIMEOUT,
        )
        found += [views.operation_summary(op) for op in answer.operations]
        token = answer.next_page_token
        if not token or len(found) >= LIST_LIMIT:
            break
    found.sort(key=lambda op: op["create_time"] or 0, reverse=True)
    return found


def states_of(request: Request) -> States | JSONResponse:
    """The `state` query parameters, or a 400 naming the unknown one."""
    wanted = [s for s in request.query_params.getlist("state") if s]
    unknown = [s for s in wanted if s not in STATES]
    if unknown:
        return error(400, f"unknown state {unknown[0]!r}; one of {', '.join(STATES)}")
    return [STATES[s] for s in wanted]


@answers_rpc_errors
async def operations(request: Request) -> Response:
    states = states_of(request)
    if isinstance(states, JSONResponse):
        return states
    return JSONResponse(await list_operations(request, states))


async def operations_stream(request: Request) -> Response:
    """The listing whenever it changes; a failed call is sent as {"error": ...}, then retried."""
    states = states_of(request)
    if isinstance(states, JSONResponse):
        return states

    async def listing() -> str:
        try:
            found: Any = await list_operations(request, states)
        except grpc.RpcError as failure:
            found = {"error": failure.details() if hasattr(failure, "details") else ""}
        return json.dumps(found, separators=(",", ":"))

    return polled_stream(listing)


@answers_rpc_errors
async def operation(request: Request) -> Response:
    metadata = metadata_of(request)
    answer = await get_operation(request, metadata)
    pool = await gateway_of(request).pool(metadata)
    return JSONResponse(await asyncio.to_thread(views.operation_detail, answer, pool))


@answers_rpc_errors
async def summary(request: Request) -> Response:
    """The operation's row (state, times, failure) without walking its tree."""
    return JSONResponse(views.operation_summary(await get_operation(request, metadata_of(request))))


async def events(request: Request) -> Response:
    """The operation's events after Last-Event-ID (or ?after=), then `end`; a failed watch
    ends the stream with a `failure` event."""
    text = request.headers.get("last-event-id") or request.query_params.get("after") or "0"
    try:
        after = int(text)
    except ValueError:
        return error(400, f"Last-Event-ID must be a sequence number, got {text!r}")
    metadata = metadata_of(request)
    gateway = gateway_of(request)
    pool = await gateway.pool(metadata)
    watch = gateway.watching.watch(operation_name(request), after, metadata)

    async def body() -> AsyncIterator[str]:
        yield f"retry: {RETRY_MS}\n\n"
        try:
            async for events in watch:
                # One write per message from the executive, each event its own SSE message.
                yield "".join(
                    sse(views.event_json(event, pool), event_id=event.sequence) for event in events
                )
            yield sse({}, event="end")
        except grpc.RpcError as failure:
            yield sse({"error": failure.details(), "code": failure.code().name}, "failure")
        finally:
            await watch.close()

    return stream(body())


@answers_rpc_errors
async def blackboard(request: Request) -> Response:
    """Every blackboard value of the operation, each with its type and JSON value."""
    metadata = metadata_of(request)
    gateway = gateway_of(request)
    pool = await gateway.pool(metadata)
    values: list[views.Json] = []
    token = ""
    while True:
        answer = await gateway.blackboard.ListValues(
            blackboard_pb2.ListValuesRequest(
                operation=operation_name(request), include_values=True, page_token=token
            ),
            metadata=metadata,
            timeout=CALL_TIMEOUT,
        )
        for item in answer.values:
            values.append(
                {
                    "key": item.key,
                    "type": item.type_url.rsplit("/", 1)[-1],
                    "value": views.any_json(item.value, pool),
                }
            )
        token = answer.next_page_token
        if not token:
            return JSONResponse(values)


def control(call: str) -> Endpoint:
    """POST /api/operations/{op}/<call>: cancel, suspend, a resume mode, start or rerun."""

    @answers_rpc_errors
    async def run(request: Request) -> Response:
        metadata = metadata_of(request)
        name = operation_name(request)
        ops = gateway_of(request).executive
        if call == "cancel":
            answer = await ops.CancelOperation(
                executive_pb2.CancelOperationRequest(name=name), metadata=metadata
            )
        elif call == "suspend":
            answer = await ops.SuspendOperation(
                executive_pb2.SuspendOperationRequest(name=name), metadata=metadata
            )
        elif call in RESUME_MODES:
            answer = await ops.ResumeOperation(
                executive_pb2.ResumeOperationRequest(name=name, mode=RESUME_MODES[call]),
                metadata=metadata,
            )
        else:
            answer = await ops.StartOperation(
                executive_pb2.StartOperationRequest(name=name, rerun=call == "rerun"),
                metadata=metadata,
            )
        return JSONResponse(views.operation_summary(answer))

    return run


CONTROLS = ("cancel", "suspend", "rerun", "start", *RESUME_MODES)


def routes() -> list[Route]:
    """The operation routes, but creation (POST /api/operations: skills_api.create)."""
    return [
        Route("/api/operations", operations),
        Route("/api/operations-stream", operations_stream),
        Route("/api/operations/{op}", operation),
        Route("/api/operations/{op}/summary", summary),
        Route("/api/operations/{op}/events", events),
        Route("/api/operations/{op}/blackboard", blackboard),
        *(
            Route(f"/api/operations/{{op}}/{call}", control(call), methods=["POST"])
            for call in CONTROLS
        ),
    ]

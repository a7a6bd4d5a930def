"""/api/operations/{op}/breakpoints and /profile: the operation page's debugging panel (its
breakpoints, set and deleted from the page, and each node's durations across runs)."""

from __future__ import annotations

from btexec.server.web import views
from btexec.server.web.context import gateway_of, get_operation, metadata_of, operation_name
from btexec.server.web.gateway import CALL_TIMEOUT
from btexec.server.web.operations_api import STATES, list_operations
from btexec.server.web.replies import answers_rpc_errors, error
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2
from btexec.v1.enums import NODE_ENDS, short_name
from starlette.requests import Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Route

# How many past runs of a tree the per-node profile reads (each is one watch, web/watching.py).
PROFILE_RUNS = 50


@answers_rpc_errors
async def breakpoints(request: Request) -> Response:
    answer = await gateway_of(request).executive.ListBreakpoints(
        executive_pb2.ListBreakpointsRequest(name=operation_name(request)),
        metadata=metadata_of(request),
        timeout=CALL_TIMEOUT,
    )
    return JSONResponse(
        [
            {
                "tree_id": point.tree_id,
                "node_id": point.node_id,
                "type": short_name(bt.BreakpointType, point.type),
                "from_decorator": decorator,
            }
            for point, decorator in zip(answer.breakpoints, answer.from_decorator, strict=False)
        ]
    )


@answers_rpc_errors
async def set_breakpoint(request: Request) -> Response:
    """{"tree_id", "node_id", "type": "BEFORE"|"AFTER", "delete": bool}; answers the list."""
    try:
        body = await request.json()
        kind = bt.BreakpointType.Value(f"BREAKPOINT_TYPE_{body['type']}")
        point = bt.Breakpoint(tree_id=str(body["tree_id"]), node_id=int(body["node_id"]), type=kind)
    except (ValueError, KeyError, TypeError) as failure:
        return error(400, f"a breakpoint is tree_id, node_id and type BEFORE|AFTER: {failure}")
    metadata = metadata_of(request)
    executive = gateway_of(request).executive
    if body.get("delete"):
        await executive.DeleteBreakpoint(
            executive_pb2.DeleteBreakpointRequest(name=operation_name(request), breakpoint=point),
            metadata=metadata,
            timeout=CALL_TIMEOUT,
        )
    else:
        await executive.CreateBreakpoint(
            executive_pb2.CreateBreakpointRequest(name=operation_name(request), breakpoint=point),
            metadata=metadata,
            timeout=CALL_TIMEOUT,
        )
    return await breakpoints(request)


@answers_rpc_errors
async def profile(request: Request) -> Response:
    """Each node's durations over the finished runs of the same tree (id and name): the
    latest PROFILE_RUNS operations, the latest execution of each (what the record keeps
    streaming), a duration from a node's first RUNNING to its end."""
    metadata = metadata_of(request)
    tree = views.metadata_of(await get_operation(request, metadata)).behavior_tree
    same = (tree.tree_id, tree.name or tree.root.name)
    done = [STATES[s] for s in ("SUCCEEDED", "FAILED", "CANCELED")]
    runs = [
        op
        for op in await list_operations(request, done)
        if (op["tree_id"], op["tree_name"]) == same
    ]
    durations: dict[str, list[float]] = {}
    for run in runs[:PROFILE_RUNS]:
        started: dict[str, float] = {}
        watch = gateway_of(request).watching.watch(run["name"], metadata=metadata)
        try:
            async for events in watch:
                for event in events:
                    if event.operation_state or event.HasField("blackboard"):
                        continue
                    key = f"{event.tree_id}/{event.node_id}"
                    at = views.millis(event.time) or 0.0
                    if event.new_state == bt.NODE_STATE_RUNNING:
                        started.setdefault(key, at)
                    elif event.new_state in NODE_ENDS and key in started:
                        durations.setdefault(key, []).append(at - started.pop(key))
        finally:
            await watch.close()
    return JSONResponse({"runs": min(len(runs), PROFILE_RUNS), "durations": durations})


def routes() -> list[Route]:
    return [
        Route("/api/operations/{op}/breakpoints", breakpoints),
        Route("/api/operations/{op}/breakpoints", set_breakpoint, methods=["POST"]),
        Route("/api/operations/{op}/profile", profile),
    ]

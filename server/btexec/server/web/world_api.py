"""/api/world: the world camera (a long poll for the next frame) and the objects' poses. An
executive without a world (serve --no-world) answers UNIMPLEMENTED: the page shows none."""

from __future__ import annotations

import grpc
from btexec.server.web import views
from btexec.server.web.context import context_of, gateway_of, metadata_of, token_of
from btexec.server.web.gateway import CALL_TIMEOUT
from btexec.server.web.replies import answers_rpc_errors, error
from btexec.v1 import world_pb2
from starlette.requests import Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Route

# What an executive without a world (serve --no-world) answers WorldService calls with.
_NO_WORLD = (grpc.StatusCode.UNIMPLEMENTED,)


@answers_rpc_errors
async def snapshot(request: Request) -> Response:
    """The newest camera frame after `after` (a long poll: at most 10 s)."""
    text = request.query_params.get("after", "0")
    if not text.isdigit():
        return error(400, f"after must be a frame number, got {text!r}")
    try:
        number, png = await context_of(request).camera.frame_after(token_of(request), int(text))
    except TimeoutError:
        return error(504, "the world rendered no frame within 10 s")
    except grpc.RpcError as failure:
        if failure.code() in _NO_WORLD:
            return Response(status_code=204, headers={"X-World": "none"})
        raise
    return Response(
        png,
        media_type="image/png",
        headers={"Cache-Control": "no-store", "X-Frame": str(number)},
    )


@answers_rpc_errors
async def objects(request: Request) -> Response:
    try:
        answer = await gateway_of(request).world.ListObjects(
            world_pb2.ListObjectsRequest(), metadata=metadata_of(request), timeout=CALL_TIMEOUT
        )
    except grpc.RpcError as failure:
        if failure.code() in _NO_WORLD:
            return JSONResponse({"world": False, "objects": []})
        raise
    return JSONResponse({"world": True, "objects": [views.message_json(o) for o in answer.objects]})


def routes() -> list[Route]:
    return [
        Route("/api/world/snapshot.png", snapshot),
        Route("/api/world/objects", objects),
    ]

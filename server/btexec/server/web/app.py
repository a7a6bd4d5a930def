"""The ASGI app: pages (static HTML + ES modules), a JSON API and Server-Sent Event streams,
each a thin translation of one executive call.

An operation's stream maps SSE ids onto WatchOperation sequence numbers: the browser sends the
last id it saw as `Last-Event-ID` when it reconnects, and that becomes `after_sequence`, so a
reconnect (even to a restarted web process) resumes exactly where it stopped.
"""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator, Awaitable, Callable
from importlib import resources
from pathlib import Path
from typing import Any

import grpc
from btexec.client.tree_files import TreeFileError, parse_tree
from btexec.server.web import views
from btexec.server.web.camera import Camera
from btexec.server.web.gateway import CALL_TIMEOUT, Gateway, Metadata, token_metadata
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import blackboard_pb2, executive_pb2, skill_pb2, world_pb2
from btexec.v1.enums import NODE_ENDS, short_name
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response, StreamingResponse
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

STATIC = Path(str(resources.files("btexec.server.web") / "static"))
SESSION_COOKIE = "btexec_session"
# How often the operations stream asks for the list; new operations appear within it.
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
# What an executive without a world (serve --no-world) answers WorldService calls with.
_NO_WORLD = (grpc.StatusCode.UNIMPLEMENTED,)
# How many past runs of a tree the per-node profile reads (each is one WatchOperation).
PROFILE_RUNS = 50
# The resume buttons: Resume keeps the mode, Continue leaves step-wise mode, Step and Next step.
_RESUME_MODES = {
    "resume": executive_pb2.RESUME_MODE_UNSPECIFIED,
    "continue": executive_pb2.RESUME_MODE_CONTINUE,
    "step": executive_pb2.RESUME_MODE_STEP,
    "next": executive_pb2.RESUME_MODE_NEXT,
}
_STATES: dict[str, executive_pb2.OperationState.ValueType] = {
    views.operation_state(v): v for v in executive_pb2.OperationState.values() if v != 0
}


def _error(status: int, message: str, code: str = "") -> JSONResponse:
    return JSONResponse({"error": message, "code": code}, status_code=status)


def _rpc_error(error: grpc.RpcError) -> JSONResponse:
    code = error.code() if hasattr(error, "code") else grpc.StatusCode.UNKNOWN
    details = (error.details() if hasattr(error, "details") else None) or str(error)
    return _error(_HTTP_OF.get(code, 500), details, code.name)


def _metadata(request: Request) -> Metadata:
    return token_metadata(request.cookies.get(SESSION_COOKIE))


def _name(request: Request) -> str:
    return f"operations/{request.path_params['op']}"


Endpoint = Callable[[Request], Awaitable[Response]]


def _answers_rpc_errors(endpoint: Endpoint) -> Endpoint:
    async def run(request: Request) -> Response:
        try:
            return await endpoint(request)
        except grpc.RpcError as error:
            return _rpc_error(error)

    return run


def _sse(data: Any, event: str = "", event_id: int | None = None) -> str:
    head = f"event: {event}\n" if event else ""
    if event_id is not None:
        head += f"id: {event_id}\n"
    return f"{head}data: {json.dumps(data, separators=(',', ':'))}\n\n"


def _stream(body: AsyncIterator[str]) -> StreamingResponse:
    return StreamingResponse(
        body,
        media_type="text/event-stream",
        headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"},
    )


def build_app(gateway: Gateway, examples: Path | None = None) -> Starlette:
    """The app for one executive; `examples` is the folder of trees offered on /skills."""

    camera = Camera(gateway)

    def page(file: str) -> Endpoint:
        async def serve(request: Request) -> Response:
            return FileResponse(STATIC / file, headers={"Cache-Control": "no-cache"})

        return serve

    async def list_operations(
        request: Request, states: list[executive_pb2.OperationState.ValueType]
    ) -> list[views.Json]:
        found: list[views.Json] = []
        token = ""
        while True:
            answer = await gateway.executive.ListOperations(
                executive_pb2.ListOperationsRequest(states=states, page_size=200, page_token=token),
                metadata=_metadata(request),
                timeout=CALL_TIMEOUT,
            )
            found += [views.operation_summary(op) for op in answer.operations]
            token = answer.next_page_token
            if not token or len(found) >= 1000:
                break
        found.sort(key=lambda op: op["create_time"] or 0, reverse=True)
        return found

    def states_of(
        request: Request,
    ) -> list[executive_pb2.OperationState.ValueType] | JSONResponse:
        wanted = [s for s in request.query_params.getlist("state") if s]
        unknown = [s for s in wanted if s not in _STATES]
        if unknown:
            return _error(400, f"unknown state {unknown[0]!r}; one of {', '.join(_STATES)}")
        return [_STATES[s] for s in wanted]

    @_answers_rpc_errors
    async def operations(request: Request) -> Response:
        states = states_of(request)
        if isinstance(states, JSONResponse):
            return states
        return JSONResponse(await list_operations(request, states))

    async def operations_stream(request: Request) -> Response:
        states = states_of(request)
        if isinstance(states, JSONResponse):
            return states

        async def body() -> AsyncIterator[str]:
            yield f"retry: {RETRY_MS}\n\n"
            last = ""
            while True:
                try:
                    listing: Any = await list_operations(request, states)
                except grpc.RpcError as error:
                    listing = {"error": error.details() if hasattr(error, "details") else ""}
                text = json.dumps(listing, separators=(",", ":"))
                if text != last:
                    last = text
                    yield f"data: {text}\n\n"
                await asyncio.sleep(LIST_POLL)

        return _stream(body())

    @_answers_rpc_errors
    async def operation(request: Request) -> Response:
        metadata = _metadata(request)
        answer = await gateway.executive.GetOperation(
            executive_pb2.GetOperationRequest(name=_name(request)),
            metadata=metadata,
            timeout=CALL_TIMEOUT,
        )
        pool = await gateway.pool(metadata)
        return JSONResponse(await asyncio.to_thread(views.operation_detail, answer, pool))

    @_answers_rpc_errors
    async def summary(request: Request) -> Response:
        """The operation's row (state, times, failure) without walking its tree."""
        answer = await gateway.executive.GetOperation(
            executive_pb2.GetOperationRequest(name=_name(request)),
            metadata=_metadata(request),
            timeout=CALL_TIMEOUT,
        )
        return JSONResponse(views.operation_summary(answer))

    async def events(request: Request) -> Response:
        text = request.headers.get("last-event-id") or request.query_params.get("after") or "0"
        try:
            after = int(text)
        except ValueError:
            return _error(400, f"Last-Event-ID must be a sequence number, got {text!r}")
        metadata = _metadata(request)
        pool = await gateway.pool(metadata)
        call = gateway.executive.WatchOperation(
            executive_pb2.WatchOperationRequest(name=_name(request), after_sequence=after),
            metadata=metadata,
        )

        async def body() -> AsyncIterator[str]:
            yield f"retry: {RETRY_MS}\n\n"
            try:
                async for event in call:
                    yield _sse(views.event_json(event, pool), event_id=event.sequence)
                yield _sse({}, event="end")
            except grpc.RpcError as error:
                yield _sse({"error": error.details(), "code": error.code().name}, "failure")
            finally:
                call.cancel()

        return _stream(body())

    @_answers_rpc_errors
    async def blackboard(request: Request) -> Response:
        metadata = _metadata(request)
        pool = await gateway.pool(metadata)
        values: list[views.Json] = []
        token = ""
        while True:
            answer = await gateway.blackboard.ListValues(
                blackboard_pb2.ListValuesRequest(
                    operation=_name(request), include_values=True, page_token=token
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
        @_answers_rpc_errors
        async def run(request: Request) -> Response:
            metadata = _metadata(request)
            name = _name(request)
            ops = gateway.executive
            if call == "cancel":
                answer = await ops.CancelOperation(
                    executive_pb2.CancelOperationRequest(name=name), metadata=metadata
                )
            elif call == "suspend":
                answer = await ops.SuspendOperation(
                    executive_pb2.SuspendOperationRequest(name=name), metadata=metadata
                )
            elif call in _RESUME_MODES:
                answer = await ops.ResumeOperation(
                    executive_pb2.ResumeOperationRequest(name=name, mode=_RESUME_MODES[call]),
                    metadata=metadata,
                )
            else:
                answer = await ops.StartOperation(
                    executive_pb2.StartOperationRequest(name=name, rerun=call == "rerun"),
                    metadata=metadata,
                )
            return JSONResponse(views.operation_summary(answer))

        return run

    @_answers_rpc_errors
    async def profile(request: Request) -> Response:
        """Each node's durations over the finished runs of the same tree (id and name): the
        latest PROFILE_RUNS operations, the latest execution of each (what the record keeps
        streaming), a duration from a node's first RUNNING to its end."""
        metadata = _metadata(request)
        this = await gateway.executive.GetOperation(
            executive_pb2.GetOperationRequest(name=_name(request)),
            metadata=metadata,
            timeout=CALL_TIMEOUT,
        )
        tree = views.metadata_of(this).behavior_tree
        same = (tree.tree_id, tree.name or tree.root.name)
        done = [_STATES[s] for s in ("SUCCEEDED", "FAILED", "CANCELED")]
        runs = [
            op
            for op in await list_operations(request, done)
            if (op["tree_id"], op["tree_name"]) == same
        ]
        durations: dict[str, list[float]] = {}
        for run in runs[:PROFILE_RUNS]:
            started: dict[str, float] = {}
            stream = gateway.executive.WatchOperation(
                executive_pb2.WatchOperationRequest(name=run["name"]), metadata=metadata
            )
            async for event in stream:
                if event.operation_state or event.HasField("blackboard"):
                    continue
                key = f"{event.tree_id}/{event.node_id}"
                at = views.millis(event.time) or 0.0
                if event.new_state == bt.NODE_STATE_RUNNING:
                    started.setdefault(key, at)
                elif event.new_state in NODE_ENDS and key in started:
                    durations.setdefault(key, []).append(at - started.pop(key))
        return JSONResponse({"runs": min(len(runs), PROFILE_RUNS), "durations": durations})

    @_answers_rpc_errors
    async def breakpoints(request: Request) -> Response:
        answer = await gateway.executive.ListBreakpoints(
            executive_pb2.ListBreakpointsRequest(name=_name(request)),
            metadata=_metadata(request),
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

    @_answers_rpc_errors
    async def set_breakpoint(request: Request) -> Response:
        """{"tree_id", "node_id", "type": "BEFORE"|"AFTER", "delete": bool}."""
        try:
            body = await request.json()
            kind = bt.BreakpointType.Value(f"BREAKPOINT_TYPE_{body['type']}")
            point = bt.Breakpoint(
                tree_id=str(body["tree_id"]), node_id=int(body["node_id"]), type=kind
            )
        except (ValueError, KeyError, TypeError) as error:
            return _error(400, f"a breakpoint is tree_id, node_id and type BEFORE|AFTER: {error}")
        metadata = _metadata(request)
        if body.get("delete"):
            await gateway.executive.DeleteBreakpoint(
                executive_pb2.DeleteBreakpointRequest(name=_name(request), breakpoint=point),
                metadata=metadata,
                timeout=CALL_TIMEOUT,
            )
        else:
            await gateway.executive.CreateBreakpoint(
                executive_pb2.CreateBreakpointRequest(name=_name(request), breakpoint=point),
                metadata=metadata,
                timeout=CALL_TIMEOUT,
            )
        return await breakpoints(request)

    @_answers_rpc_errors
    async def skills(request: Request) -> Response:
        answer = await gateway.skills.ListSkills(
            skill_pb2.ListSkillsRequest(), metadata=_metadata(request), timeout=CALL_TIMEOUT
        )
        states = {s.address: views.message_json(s) for s in answer.servers}
        listed = []
        for skill in answer.skills:
            listed.append(
                {
                    "id": skill.id,
                    "description": skill.description,
                    "parameter_type": skill.parameter_type,
                    "return_type": skill.return_type,
                    "parameter_fields": _fields(skill, skill.parameter_type),
                    "return_fields": _fields(skill, skill.return_type),
                    "server_address": skill.server_address,
                    "server_state": short_name(skill_pb2.SkillServerState, skill.server_state),
                }
            )
        return JSONResponse({"skills": listed, "servers": list(states.values())})

    async def example_list(request: Request) -> Response:
        return JSONResponse(await asyncio.to_thread(_example_names, examples))

    @_answers_rpc_errors
    async def create(request: Request) -> Response:
        """A tree from the page (text and format) or from the examples folder, then started."""
        try:
            body = await request.json()
        except ValueError:
            return _error(400, "the request body must be JSON")
        if not isinstance(body, dict):
            return _error(400, "the request body must be a JSON object")
        source = str(body.get("source") or "the uploaded tree")
        text, fmt = body.get("text"), str(body.get("format") or "json")
        example = body.get("example")
        if example:
            if str(example) not in await asyncio.to_thread(_example_names, examples):
                return _error(404, f"no example tree named {example!r}")
            path = (examples or Path()) / str(example)
            text = await asyncio.to_thread(path.read_text, encoding="utf-8")
            fmt, source = path.suffix[1:], path.name
        if not isinstance(text, str) or not text.strip():
            return _error(400, "no tree given: choose a file or an example")
        metadata = _metadata(request)
        pool = await gateway.pool(metadata)
        try:
            tree = await asyncio.to_thread(parse_tree, text, fmt, source, pool)
        except TreeFileError as error:
            return _error(400, str(error), "INVALID_TREE")
        created = await gateway.executive.CreateOperation(
            executive_pb2.CreateOperationRequest(behavior_tree=tree),
            metadata=metadata,
            timeout=CALL_TIMEOUT,
        )
        if body.get("start", True):
            created = await gateway.executive.StartOperation(
                executive_pb2.StartOperationRequest(name=created.name), metadata=metadata
            )
        return JSONResponse(views.operation_summary(created))

    @_answers_rpc_errors
    async def snapshot(request: Request) -> Response:
        """The newest camera frame after `after` (a long poll: at most 10 s)."""
        text = request.query_params.get("after", "0")
        if not text.isdigit():
            return _error(400, f"after must be a frame number, got {text!r}")
        try:
            number, png = await camera.frame_after(
                request.cookies.get(SESSION_COOKIE, ""), int(text)
            )
        except TimeoutError:
            return _error(504, "the world rendered no frame within 10 s")
        except grpc.RpcError as error:
            if error.code() in _NO_WORLD:
                return Response(status_code=204, headers={"X-World": "none"})
            raise
        return Response(
            png,
            media_type="image/png",
            headers={"Cache-Control": "no-store", "X-Frame": str(number)},
        )

    @_answers_rpc_errors
    async def objects(request: Request) -> Response:
        try:
            answer = await gateway.world.ListObjects(
                world_pb2.ListObjectsRequest(), metadata=_metadata(request), timeout=CALL_TIMEOUT
            )
        except grpc.RpcError as error:
            if error.code() in _NO_WORLD:
                return JSONResponse({"world": False, "objects": []})
            raise
        return JSONResponse(
            {"world": True, "objects": [views.message_json(o) for o in answer.objects]}
        )

    roles: dict[str, str] = {}

    async def role_of(token: str) -> str:
        """'viewer' when the executive refuses this token any control, else 'operator'.

        Asked once per token (the answer is kept): StartOperation on an operation that cannot
        exist is refused PERMISSION_DENIED for a viewer before any lookup, NOT_FOUND otherwise.
        """
        if token not in roles:
            try:
                await gateway.executive.StartOperation(
                    executive_pb2.StartOperationRequest(name="operations/-"),
                    metadata=token_metadata(token),
                    timeout=CALL_TIMEOUT,
                )
                roles[token] = "operator"
            except grpc.RpcError as error:
                denied = error.code() == grpc.StatusCode.PERMISSION_DENIED
                roles[token] = "viewer" if denied else "operator"
        return roles[token]

    async def session(request: Request) -> Response:
        """Whether the executive takes this browser's calls, and whether it may control."""
        try:
            await gateway.executive.ListOperations(
                executive_pb2.ListOperationsRequest(page_size=1),
                metadata=_metadata(request),
                timeout=CALL_TIMEOUT,
            )
        except grpc.RpcError as error:
            if error.code() == grpc.StatusCode.UNAUTHENTICATED:
                return JSONResponse({"signed_in": False, "needs_token": True})
            return _rpc_error(error)
        token = request.cookies.get(SESSION_COOKIE, "")
        return JSONResponse(
            {
                "signed_in": True,
                "token": bool(token),
                "role": await role_of(token),
                "executive": gateway.address,
            }
        )

    async def login(request: Request) -> Response:
        try:
            body = await request.json()
        except ValueError:
            return _error(400, 'the request body must be JSON: {"token": "..."}')
        token = str(body.get("token") or "").strip() if isinstance(body, dict) else ""
        if not token:
            return _error(400, "a token is required")
        try:
            await gateway.executive.ListOperations(
                executive_pb2.ListOperationsRequest(page_size=1),
                metadata=token_metadata(token),
                timeout=CALL_TIMEOUT,
            )
        except grpc.RpcError as error:
            return _rpc_error(error)
        answer = JSONResponse({"signed_in": True})
        answer.set_cookie(SESSION_COOKIE, token, httponly=True, samesite="strict")
        return answer

    async def logout(request: Request) -> Response:
        answer = JSONResponse({"signed_in": False})
        answer.delete_cookie(SESSION_COOKIE)
        return answer

    routes = [
        Route("/", page("index.html")),
        Route("/operations/{op}", page("operation.html")),
        Route("/skills", page("skills.html")),
        Route("/api/session", session),
        Route("/api/login", login, methods=["POST"]),
        Route("/api/logout", logout, methods=["POST"]),
        Route("/api/operations", operations),
        Route("/api/operations", create, methods=["POST"]),
        Route("/api/operations-stream", operations_stream),
        Route("/api/operations/{op}", operation),
        Route("/api/operations/{op}/summary", summary),
        Route("/api/operations/{op}/events", events),
        Route("/api/operations/{op}/blackboard", blackboard),
        Route("/api/operations/{op}/breakpoints", breakpoints),
        Route("/api/operations/{op}/profile", profile),
        Route("/api/operations/{op}/breakpoints", set_breakpoint, methods=["POST"]),
        Route("/api/skills", skills),
        Route("/api/examples", example_list),
        Route("/api/world/snapshot.png", snapshot),
        Route("/api/world/objects", objects),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ]
    for call in ("cancel", "suspend", "rerun", "start", *_RESUME_MODES):
        routes.append(Route(f"/api/operations/{{op}}/{call}", control(call), methods=["POST"]))
    app = Starlette(routes=routes)
    app.state.camera = camera  # serve() stops its pumps
    return app


def _example_names(examples: Path | None) -> list[str]:
    """The tree files in the examples folder (blocking: run off the loop)."""
    if examples is None or not examples.is_dir():
        return []
    return sorted(p.name for p in examples.iterdir() if p.suffix in (".json", ".txtpb"))


def _fields(skill: skill_pb2.Skill, full_name: str) -> list[views.Json]:
    """The fields of one of the skill's messages, from its own descriptor set."""
    prefix, _, short = full_name.rpartition(".")
    for file in skill.file_descriptor_set.file:
        if file.package != prefix:
            continue
        for message in file.message_type:
            if message.name == short:
                return [
                    {
                        "name": f.name,
                        "type": f.type_name.lstrip(".") or _TYPE_NAMES.get(f.type, str(f.type)),
                        "repeated": f.label == 3,
                    }
                    for f in message.field
                ]
    return []


_TYPE_NAMES = {
    1: "double",
    2: "float",
    3: "int64",
    4: "uint64",
    5: "int32",
    8: "bool",
    9: "string",
    12: "bytes",
    13: "uint32",
    17: "sint32",
    18: "sint64",
}

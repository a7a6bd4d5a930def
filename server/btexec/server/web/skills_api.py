"""/api/skills, /api/examples and POST /api/operations: the skills page, which lists the
executive's skills (with their message fields) and starts a tree uploaded or picked from the
examples folder."""

from __future__ import annotations

import asyncio
from pathlib import Path

from btexec.client.tree_files import TreeFileError, parse_tree
from btexec.server.web import views
from btexec.server.web.context import context_of, gateway_of, metadata_of
from btexec.server.web.gateway import CALL_TIMEOUT
from btexec.server.web.replies import answers_rpc_errors, error
from btexec.v1 import executive_pb2, skill_pb2
from btexec.v1.enums import short_name
from starlette.requests import Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Route

# FieldDescriptorProto.Type -> its proto name, for the scalar types a skill message may hold.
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


@answers_rpc_errors
async def skills(request: Request) -> Response:
    answer = await gateway_of(request).skills.ListSkills(
        skill_pb2.ListSkillsRequest(), metadata=metadata_of(request), timeout=CALL_TIMEOUT
    )
    states = {s.address: views.message_json(s) for s in answer.servers}
    listed = [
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
        for skill in answer.skills
    ]
    return JSONResponse({"skills": listed, "servers": list(states.values())})


async def example_list(request: Request) -> Response:
    return JSONResponse(await asyncio.to_thread(_example_names, context_of(request).examples))


async def _tree_text(
    body: dict[str, object], examples: Path | None
) -> tuple[str, str, str] | JSONResponse:
    """(text, format, source) of the tree the page sent or named, or the 4xx saying why not."""
    source = str(body.get("source") or "the uploaded tree")
    text, fmt = body.get("text"), str(body.get("format") or "json")
    example = body.get("example")
    if example:
        if str(example) not in await asyncio.to_thread(_example_names, examples):
            return error(404, f"no example tree named {example!r}")
        path = (examples or Path()) / str(example)
        text = await asyncio.to_thread(path.read_text, encoding="utf-8")
        fmt, source = path.suffix[1:], path.name
    if not isinstance(text, str) or not text.strip():
        return error(400, "no tree given: choose a file or an example")
    return text, fmt, source


@answers_rpc_errors
async def create(request: Request) -> Response:
    """A tree from the page (text and format) or from the examples folder, then started."""
    try:
        body = await request.json()
    except ValueError:
        return error(400, "the request body must be JSON")
    if not isinstance(body, dict):
        return error(400, "the request body must be a JSON object")
    given = await _tree_text(body, context_of(request).examples)
    if isinstance(given, JSONResponse):
        return given
    metadata = metadata_of(request)
    gateway = gateway_of(request)
    pool = await gateway.pool(metadata)
    try:
        tree = await asyncio.to_thread(parse_tree, *given, pool)
    except TreeFileError as failure:
        return error(400, str(failure), "INVALID_TREE")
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


def routes() -> list[Route]:
    return [
        Route("/api/skills", skills),
        Route("/api/examples", example_list),
        Route("/api/operations", create, methods=["POST"]),
    ]

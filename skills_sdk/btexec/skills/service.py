"""The SkillService servicer: runs declared skills for the executive."""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING, Any, NoReturn, TypeAlias, cast

import grpc
from btexec.skills.context import SkillContext
from btexec.skills.definition import SkillDefinition
from btexec.skills.descriptors import describe
from btexec.skills.errors import SkillError
from btexec.skills.quoting import bounded
from btexec.skills.running import Failed, Failure, SkillRuns
from btexec.v1 import skill_pb2, skill_pb2_grpc
from google.protobuf import any_pb2
from google.protobuf.message import DecodeError, Message
from google.rpc import code_pb2, status_pb2
from grpc_status import rpc_status

if TYPE_CHECKING:
    Context: TypeAlias = grpc.aio.ServicerContext[Any, Any]

TYPE_URL_PREFIX = "type.googleapis.com/"
_FAILURE_CODES = {
    Failure.BROKEN: grpc.StatusCode.INTERNAL,
    Failure.STOPPING: grpc.StatusCode.UNAVAILABLE,
}


class _Entry:
    """A definition with what the call path needs precomputed."""

    __slots__ = ("definition", "parameter_type", "return_type_url")

    def __init__(self, definition: SkillDefinition) -> None:
        self.definition = definition
        self.parameter_type = definition.parameters.DESCRIPTOR.full_name
        self.return_type_url = TYPE_URL_PREFIX + definition.returns.DESCRIPTOR.full_name


class SkillServicer(skill_pb2_grpc.SkillServiceServicer):
    """Serves a fixed set of skills; the call path does no descriptor work."""

    def __init__(self, skills: Iterable[SkillDefinition]) -> None:
        self._entries: dict[str, _Entry] = {}
        for definition in skills:
            if definition.name in self._entries:
                raise ValueError(f"skill '{definition.name}' is declared twice")
            self._entries[definition.name] = _Entry(definition)
        self.runs = SkillRuns()
        self._description = skill_pb2.DescribeSkillsResponse(
            skills=[describe(e.definition) for e in self._entries.values()]
        )

    async def DescribeSkills(
        self, request: skill_pb2.DescribeSkillsRequest, context: Context
    ) -> skill_pb2.DescribeSkillsResponse:
        return self._description

    async def ExecuteSkill(
        self, request: skill_pb2.ExecuteSkillRequest, context: Context
    ) -> skill_pb2.ExecuteSkillResponse:
        entry = self._entries.get(request.skill_id)
        if entry is None:
            known = ", ".join(sorted(self._entries)) or "none"
            message = f"unknown skill '{request.skill_id}' (this server has: {known})"
            await _abort(context, grpc.StatusCode.NOT_FOUND, message)
        try:
            params = _unpack(entry, request.parameters)
        except ValueError as error:
            await _abort(context, grpc.StatusCode.INVALID_ARGUMENT, str(error))
        skill_context = SkillContext.from_proto(request.context, context.time_remaining())
        outcome = await self.runs.run(entry.definition, params, skill_context)
        if isinstance(outcome, SkillError):
            await context.abort_with_status(_skill_error_status(outcome))
            raise AssertionError("ServicerContext.abort_with_status returned")
        if isinstance(outcome, Failed):
            code = _FAILURE_CODES[outcome.kind]
            await _abort(context, code, outcome.message)
        return skill_pb2.ExecuteSkillResponse(
            result=any_pb2.Any(type_url=entry.return_type_url, value=outcome.SerializeToString())
        )


async def _abort(context: Context, code: grpc.StatusCode, message: str) -> NoReturn:
    await context.abort(code, message)
    raise AssertionError("ServicerContext.abort returned")


def _unpack(entry: _Entry, value: any_pb2.Any) -> Message:
    """The parameter message; an unset Any means the declared defaults."""
    definition = entry.definition
    if not value.type_url and not value.value:
        return definition.default_parameters()
    got = value.type_url.rpartition("/")[2]
    if got != entry.parameter_type:
        raise ValueError(
            f"skill '{definition.name}' expects parameters of type {entry.parameter_type},"
            f" got {got or repr(value.type_url)}"
        )
    try:
        return definition.parameters.FromString(value.value)
    except DecodeError as error:
        raise ValueError(
            f"skill '{definition.name}': parameters are not a valid {got}: {error}"
        ) from None


def _skill_error_status(error: SkillError) -> grpc.Status:
    """ABORTED with the SkillError as detail; its message bounded, since a status over gRPC's
    metadata limit never reaches the caller (it would get RESOURCE_EXHAUSTED instead)."""
    message = bounded(error.message)
    detail = any_pb2.Any()
    detail.Pack(skill_pb2.SkillError(code=error.code, message=message))
    status = status_pb2.Status(code=code_pb2.ABORTED, message=message, details=[detail])
    return cast(grpc.Status, rpc_status.to_status(status))

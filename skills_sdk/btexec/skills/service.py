"""The SkillService servicer: runs declared skills for the executive."""

from __future__ import annotations

from collections.abc import AsyncIterator, Iterable
from typing import TYPE_CHECKING, Any, NoReturn, TypeAlias, cast

import grpc
from btexec.skills.call_stream import Refusal, serve_calls
from btexec.skills.context import SkillContext
from btexec.skills.definition import SkillDefinition
from btexec.skills.descriptors import describe
from btexec.skills.errors import SkillError
from btexec.skills.quoting import bounded
from btexec.skills.running import Failed, Failure, Outcome, SkillRuns, Started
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
        outcome = await self.execute(request, context.time_remaining())
        if isinstance(outcome, Refusal):
            if outcome.skill_error is not None:
                await context.abort_with_status(_skill_error_status(outcome.skill_error))
                raise AssertionError("ServicerContext.abort_with_status returned")
            await _abort(context, outcome.code, outcome.message)
        return outcome

    async def ExecuteSkillCalls(
        self, requests: AsyncIterator[skill_pb2.ExecuteSkillCallsRequest], context: Context
    ) -> AsyncIterator[skill_pb2.ExecuteSkillCallsResponse]:
        """ExecuteSkill's calls multiplexed on one stream (btexec.skills.call_stream)."""
        async for response in serve_calls(self.start, requests):
            yield response

    async def execute(
        self, request: skill_pb2.ExecuteSkillRequest, time_remaining: float | None
    ) -> skill_pb2.ExecuteSkillResponse | Refusal:
        """One ExecuteSkill call: the response, or the status the call ends with.
        Cancelling the awaiting task cancels the skill."""
        prepared = self._prepare(request, time_remaining)
        if isinstance(prepared, Refusal):
            return prepared
        entry, params, skill_context = prepared
        return _answer(entry, await self.runs.run(entry.definition, params, skill_context))

    def start(
        self, request: skill_pb2.ExecuteSkillRequest, time_remaining: float | None
    ) -> RunningCall | Refusal:
        """One ExecuteSkillCalls call, started (its skill in its own task, as ExecuteSkill
        runs it), or the status it ends with at once. No coroutine: the stream hands the
        call's end over from the skill's future, not from a task awaiting it."""
        prepared = self._prepare(request, time_remaining)
        if isinstance(prepared, Refusal):
            return prepared
        entry, params, skill_context = prepared
        started = self.runs.start(entry.definition, params, skill_context)
        if isinstance(started, Failed):
            return Refusal(_FAILURE_CODES[started.kind], started.message)
        return RunningCall(self.runs, entry, skill_context, started)

    def _prepare(
        self, request: skill_pb2.ExecuteSkillRequest, time_remaining: float | None
    ) -> tuple[_Entry, Message, SkillContext] | Refusal:
        """The call's skill, parameters and context, or why it cannot run."""
        entry = self._entries.get(request.skill_id)
        if entry is None:
            known = ", ".join(sorted(self._entries)) or "none"
            message = f"unknown skill '{request.skill_id}' (this server has: {known})"
            return Refusal(grpc.StatusCode.NOT_FOUND, message)
        try:
            params = _unpack(entry, request.parameters)
        except ValueError as error:
            return Refusal(grpc.StatusCode.INVALID_ARGUMENT, str(error))
        return entry, params, SkillContext.from_proto(request.context, time_remaining)


class RunningCall:
    """A call started by SkillServicer.start: `ended` is done when the skill is."""

    __slots__ = ("_context", "_entry", "_runs", "_started", "ended")

    def __init__(
        self, runs: SkillRuns, entry: _Entry, context: SkillContext, started: Started
    ) -> None:
        self._runs = runs
        self._entry = entry
        self._context = context
        self._started = started
        self.ended = started.ended

    def outcome(self) -> skill_pb2.ExecuteSkillResponse | Refusal:
        """Once `ended` is done: the response, or the status the call ends with."""
        definition = self._entry.definition
        return _answer(self._entry, self._runs.ended_outcome(definition, self._context, self.ended))

    def cancel(self) -> None:
        """The caller gave up: the skill is cancelled as a cancelled ExecuteSkill's is."""
        self._runs.cancel(self._entry.definition, self._started.task, self._context)


def _answer(entry: _Entry, outcome: Outcome) -> skill_pb2.ExecuteSkillResponse | Refusal:
    """The response to a call that ended with `outcome`, or its status."""
    if isinstance(outcome, SkillError):
        message = bounded(outcome.message)
        return Refusal(
            grpc.StatusCode.ABORTED,
            message,
            skill_pb2.SkillError(code=outcome.code, message=message),
        )
    if isinstance(outcome, Failed):
        return Refusal(_FAILURE_CODES[outcome.kind], outcome.message)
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


def _skill_error_status(error: skill_pb2.SkillError) -> grpc.Status:
    """ABORTED with the SkillError (its message already bounded, since a status over gRPC's
    metadata limit never reaches the caller: it would get RESOURCE_EXHAUSTED) as detail."""
    detail = any_pb2.Any()
    detail.Pack(error)
    status = status_pb2.Status(code=code_pb2.ABORTED, message=error.message, details=[detail])
    return cast(grpc.Status, rpc_status.to_status(status))

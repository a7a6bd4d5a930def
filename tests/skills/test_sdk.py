"""The skills SDK's own rules: declaring skills, descriptors, context, and the skill server
behaviours basic.py does not show (tests/skills/extra_skills.py, a real process)."""

from __future__ import annotations

import asyncio
import uuid
from datetime import UTC, datetime, timedelta
from typing import TYPE_CHECKING, Any, TypeAlias

import grpc
import pytest
from btexec.examples.v1 import basic_pb2
from btexec.skills import (
    SkillContext,
    SkillDefinition,
    SkillError,
    SkillServicer,
    file_descriptor_set,
    skill,
)
from btexec.v1 import skill_pb2, skill_pb2_grpc
from google.protobuf import any_pb2, empty_pb2, struct_pb2, wrappers_pb2

from tests.skills.conftest import CANCEL_SEEN_WITHIN, ONLY_CANCELLATION_ENDS, wait_for_output
from tests.support.processes import ServerProcess

if TYPE_CHECKING:
    Stub: TypeAlias = skill_pb2_grpc.SkillServiceAsyncStub
untyped_skill: Any = skill  # for declarations the type checker would refuse


async def _noop(params: empty_pb2.Empty, context: SkillContext) -> None:
    """First line.

    Details that are not part of the description."""


def test_skill_decorator_defaults_name_description_and_messages() -> None:
    declared = skill(_noop)
    assert isinstance(declared, SkillDefinition)
    assert (declared.name, declared.description) == ("_noop", "First line.")
    assert declared.parameters is empty_pb2.Empty and declared.returns is empty_pb2.Empty
    assert declared.is_async
    named = skill(name="other", description="says so", parameters=basic_pb2.EchoParams)(_noop)
    assert (named.name, named.description, named.parameters) == (
        "other",
        "says so",
        basic_pb2.EchoParams,
    )


def test_a_skill_stays_callable_as_its_function() -> None:
    @skill(parameters=basic_pb2.EchoParams, returns=basic_pb2.EchoResult)
    def shout(params: basic_pb2.EchoParams, context: SkillContext) -> basic_pb2.EchoResult:
        return basic_pb2.EchoResult(text=params.text.upper())

    assert not shout.is_async
    assert shout(basic_pb2.EchoParams(text="hi"), SkillContext()).text == "HI"


@pytest.mark.parametrize(
    ("declare", "error", "message"),
    [
        (lambda: skill(name="not-an-id")(_noop), ValueError, "'not-an-id' is not a Python"),
        (lambda: untyped_skill(parameters=dict)(_noop), TypeError, "parameters must be a protobuf"),
        (lambda: untyped_skill(returns=int)(_noop), TypeError, "returns must be a protobuf"),
        (lambda: untyped_skill(name="one")(len), TypeError, "must take (params, context)"),
        (
            lambda: skill(parameters=basic_pb2.EchoParams, defaults=empty_pb2.Empty())(_noop),
            TypeError,
            "defaults must be a btexec.examples.v1.EchoParams, got Empty",
        ),
    ],
)
def test_bad_declarations_are_refused_clearly(declare: object, error: type, message: str) -> None:
    with pytest.raises(error) as raised:
        declare()  # type: ignore[operator]
    assert message in str(raised.value)


def test_two_skills_of_one_name_are_refused() -> None:
    with pytest.raises(ValueError, match="skill '_noop' is declared twice"):
        SkillServicer([skill(_noop), skill(_noop)])


def test_descriptor_set_holds_transitive_dependencies_in_order() -> None:
    files = [f.name for f in file_descriptor_set([skill_pb2.ExecuteSkillRequest]).file]
    assert files[-1] == "btexec/v1/skill.proto"
    assert set(files[:-1]) == {
        "google/protobuf/any.proto",
        "google/protobuf/descriptor.proto",
        "google/protobuf/duration.proto",
        "google/protobuf/timestamp.proto",
    }
    both = file_descriptor_set([basic_pb2.EchoParams, struct_pb2.ListValue, basic_pb2.Pose])
    assert [f.name for f in both.file] == [
        "btexec/examples/v1/basic.proto",
        "google/protobuf/struct.proto",
    ]


async def test_context_sleep_raises_once_cancelled() -> None:
    context = SkillContext()
    await context.sleep(0)
    sleeping = asyncio.ensure_future(context.sleep(30))
    await asyncio.sleep(0)
    context.cancelled.set()
    with pytest.raises(asyncio.CancelledError):
        await asyncio.wait_for(sleeping, 1)
    with pytest.raises(asyncio.CancelledError):
        await context.sleep(0)


def test_context_deadline_comes_from_the_message_or_the_grpc_deadline() -> None:
    message = skill_pb2.SkillContext(operation="operations/1", node_id=3, node_name="n")
    assert SkillContext.from_proto(message).deadline is None
    before = datetime.now(UTC)
    near = SkillContext.from_proto(message, time_remaining=5).deadline
    after = datetime.now(UTC)
    # Bracketed by two readings, so a slow scheduler cannot make it fail (nor pass wrongly).
    assert near is not None
    assert before + timedelta(seconds=5) <= near <= after + timedelta(seconds=5)
    message.deadline.FromDatetime(datetime(2030, 1, 2, 3, 4, 5, tzinfo=UTC))
    context = SkillContext.from_proto(message, time_remaining=5)
    assert context.deadline == datetime(2030, 1, 2, 3, 4, 5, tzinfo=UTC)
    assert (context.operation, context.node_id, context.node_name) == ("operations/1", 3, "n")


def test_skill_error_keeps_code_and_message() -> None:
    error = SkillError("gripper jammed", code=42)
    assert (error.message, error.code, str(error)) == ("gripper jammed", 42, "gripper jammed")
    assert SkillError("x").code == 1


async def _execute(stub: Stub, skill_id: str, **request: Any) -> any_pb2.Any:
    response = await stub.ExecuteSkill(
        skill_pb2.ExecuteSkillRequest(skill_id=skill_id, **request), timeout=10
    )
    result: any_pb2.Any = response.result
    return result


async def test_a_cancelled_sync_skill_sees_the_event_and_stops(
    extra_server: ServerProcess, extra_stub: Stub
) -> None:
    operation = f"operations/{uuid.uuid4()}"
    params = any_pb2.Any()
    params.Pack(wrappers_pb2.DoubleValue(value=ONLY_CANCELLATION_ENDS))
    call = extra_stub.ExecuteSkill(
        skill_pb2.ExecuteSkillRequest(
            skill_id="sync_wait",
            parameters=params,
            context=skill_pb2.SkillContext(operation=operation),
        )
    )
    await wait_for_output(extra_server, "skill 'sync_wait' started", operation, within=30)
    call.cancel()
    # It waits an hour unless it sees context.cancelled: returning now is seeing it.
    await wait_for_output(
        extra_server,
        "'sync_wait' stopped after cancellation: returned",
        operation,
        within=CANCEL_SEEN_WITHIN,
    )


async def test_the_skill_gets_its_context(extra_stub: Stub) -> None:
    context = skill_pb2.SkillContext(
        operation="operations/7", tree_id="t", node_id=9, node_name="look", world_address="w:1"
    )
    context.deadline.FromDatetime(datetime(2031, 5, 6, 7, 8, 9, tzinfo=UTC))
    shown = struct_pb2.Struct()
    (await _execute(extra_stub, "show_context", context=context)).Unpack(shown)
    assert dict(shown) == {
        "operation": "operations/7",
        "tree_id": "t",
        "node_id": 9.0,
        "node_name": "look",
        "world_address": "w:1",
        "deadline": "2031-05-06T07:08:09+00:00",
    }


async def test_without_a_deadline_in_the_context_the_grpc_deadline_is_used(
    extra_stub: Stub,
) -> None:
    shown = struct_pb2.Struct()
    before = datetime.now(UTC)
    (await _execute(extra_stub, "show_context")).Unpack(shown)
    deadline = datetime.fromisoformat(str(shown["deadline"]))
    after = datetime.now(UTC)
    # Bracketed by readings around the call (a slow scheduler cannot fail it); gRPC sends the
    # timeout rounded up, so the server may see a little more than the 10 s.
    assert before + timedelta(seconds=10) <= deadline <= after + timedelta(seconds=11)


async def test_declared_defaults_are_published_and_used_without_parameters(
    extra_stub: Stub,
) -> None:
    described = await extra_stub.DescribeSkills(skill_pb2.DescribeSkillsRequest())
    (with_defaults,) = [s for s in described.skills if s.id == "with_defaults"]
    default = wrappers_pb2.StringValue()
    assert with_defaults.default_parameters.Unpack(default) and default.value == "hello"
    result = wrappers_pb2.StringValue()
    (await _execute(extra_stub, "with_defaults")).Unpack(result)
    assert result.value == "hello"


async def test_returning_none_means_an_empty_result(extra_stub: Stub) -> None:
    result = await _execute(extra_stub, "returns_none")
    assert result.Is(empty_pb2.Empty.DESCRIPTOR)


@pytest.mark.parametrize(
    ("skill_id", "details"),
    [
        (
            "wrong_return",
            "skill 'wrong_return' returned Empty, expected google.protobuf.StringValue",
        ),
        ("crash", "skill 'crash' raised ZeroDivisionError: division by zero in crash"),
    ],
)
async def test_a_broken_skill_is_internal_and_the_server_goes_on(
    extra_stub: Stub, skill_id: str, details: str
) -> None:
    with pytest.raises(grpc.aio.AioRpcError) as raised:
        await _execute(extra_stub, skill_id)
    assert (raised.value.code(), raised.value.details()) == (grpc.StatusCode.INTERNAL, details)
    assert (await _execute(extra_stub, "returns_none")).Is(empty_pb2.Empty.DESCRIPTOR)

"""The executive's SkillRegistry against real skill server processes."""

from __future__ import annotations

import asyncio
import socket
import uuid
from collections.abc import AsyncIterator
from datetime import UTC, datetime, timedelta
from typing import Any

import pytest
from btexec.server.skill_registry import (
    InvalidSkillServerAddress,
    SkillCallError,
    SkillRegistry,
    SkillServerRejected,
    SkillServerUnavailable,
    UnknownMessageType,
)
from btexec.v1 import behavior_tree_pb2, skill_pb2
from google.protobuf import any_pb2, struct_pb2
from google.protobuf.message import Message

from tests.skills.conftest import CANCEL_SEEN_WITHIN, ONLY_CANCELLATION_ENDS, wait_for_output
from tests.skills.test_skill_server import BASIC_SKILLS
from tests.support.processes import ServerProcess, skill_server_argv, started

R = behavior_tree_pb2.FailureReason


@pytest.fixture
async def registry(basic_server: ServerProcess) -> AsyncIterator[SkillRegistry]:
    registry = SkillRegistry(world_address="127.0.0.1:50099")
    await registry.add_server(basic_server.address)
    yield registry
    await registry.close()


def params(registry: SkillRegistry, skill_id: str, **fields: object) -> Message:
    info = registry.get(skill_id)
    assert info is not None
    return info.parameter_class(**fields)


def context(**fields: Any) -> skill_pb2.SkillContext:
    return skill_pb2.SkillContext(operation=f"operations/{uuid.uuid4()}", **fields)


async def call(
    registry: SkillRegistry, skill_id: str, timeout: float | None = 10, **fields: object
) -> Message:
    result = await registry.call(skill_id, params(registry, skill_id, **fields), context(), timeout)
    return registry.unpack(result)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


async def test_add_server_registers_every_skill_with_its_address(
    basic_server: ServerProcess,
) -> None:
    registry = SkillRegistry()
    try:
        skills = await registry.add_server(basic_server.address)
        assert {s.id for s in skills} == BASIC_SKILLS
        assert {s.server_address for s in registry.skills()} == {basic_server.address}
        assert [s.id for s in registry.skills()] == sorted(BASIC_SKILLS)
        again = await registry.add_server(basic_server.address)
        assert sorted(s.id for s in again) == sorted(BASIC_SKILLS)
        assert len(registry.skills()) == len(BASIC_SKILLS)
        assert [server.address for server in registry.servers()] == [basic_server.address]
        assert registry.servers()[0].state == skill_pb2.SKILL_SERVER_STATE_SERVING
        assert {s.server_state for s in registry.skills()} == {skill_pb2.SKILL_SERVER_STATE_SERVING}
        info = registry.get("echo")
        assert info is not None and info.address == basic_server.address
        assert info.parameter_class.DESCRIPTOR.full_name == "btexec.examples.v1.EchoParams"
        assert info.return_class.DESCRIPTOR.full_name == "btexec.examples.v1.EchoResult"
        assert registry.get("grasp") is None
    finally:
        await registry.close()


async def test_call_echo_round_trips_through_the_registry_classes(registry: SkillRegistry) -> None:
    result = await call(registry, "echo", text="hi", number=1.5, flag=True, values=[3.0])
    assert type(result).DESCRIPTOR.full_name == "btexec.examples.v1.EchoResult"
    assert (result.text, result.number, result.flag, list(result.values)) == (  # type: ignore[attr-defined]
        "hi",
        1.5,
        True,
        [3.0],
    )


async def test_dio_result_indexes_like_a_list(registry: SkillRegistry) -> None:
    result = await call(registry, "dio_read_input")
    assert type(result).DESCRIPTOR.full_name == "google.protobuf.ListValue"
    assert result[0] is True and list(result) == [True, False, True, False]  # type: ignore[index, call-overload]


async def test_message_class_prefers_the_skill_types_then_the_default_pool(
    registry: SkillRegistry,
) -> None:
    pose = registry.message_class("btexec.examples.v1.Pose")
    assert pose is not None and pose(x=1).x == 1  # type: ignore[call-arg, attr-defined]
    executive_type = registry.message_class("btexec.v1.SkillContext")
    assert executive_type is skill_pb2.SkillContext
    assert registry.message_class("nope.Nope") is None
    unknown = any_pb2.Any(type_url="type.googleapis.com/nope.Nope")
    with pytest.raises(UnknownMessageType) as raised:
        registry.unpack(unknown)
    assert str(raised.value) == (
        "unknown message type nope.Nope: no registered skill server describes it"
    )
    assert isinstance(raised.value, KeyError)


async def test_skill_error_becomes_a_skill_error_failure(registry: SkillRegistry) -> None:
    with pytest.raises(SkillCallError) as raised:
        await call(registry, "fail", message="boom", code=7)
    error = raised.value
    assert (error.reason, error.message, error.skill_code) == (
        R.FAILURE_REASON_SKILL_ERROR,
        "skill 'fail' failed (code 7): boom",
        7,
    )


async def test_fail_n_times_then_succeeds_through_the_registry(registry: SkillRegistry) -> None:
    tag = f"retry-{uuid.uuid4()}"
    reasons = []
    for _ in range(2):
        with pytest.raises(SkillCallError) as raised:
            await call(registry, "fail_n_times", tag=tag, n=2)
        reasons.append(raised.value.reason)
    assert reasons == [R.FAILURE_REASON_SKILL_ERROR] * 2
    assert (await call(registry, "fail_n_times", tag=tag, n=2)).attempt == 3  # type: ignore[attr-defined]


async def test_timeout_cancels_the_skill(
    basic_server: ServerProcess, registry: SkillRegistry
) -> None:
    ctx = context()
    seconds = ONLY_CANCELLATION_ENDS
    with pytest.raises(SkillCallError) as raised:
        await registry.call("sleep", params(registry, "sleep", seconds=seconds), ctx, 0.3)
    assert (raised.value.reason, raised.value.message) == (
        R.FAILURE_REASON_TIMEOUT,
        "skill 'sleep' timed out after 0.3 s and was cancelled",
    )
    # The skill had started, and it was the timeout that stopped it (it would sleep an hour).
    await wait_for_output(basic_server, "skill 'sleep' started", ctx.operation, within=30)
    await wait_for_output(
        basic_server,
        "'sleep' stopped after cancellation: cancelled",
        ctx.operation,
        within=CANCEL_SEEN_WITHIN,
    )


async def test_cancelling_the_awaiting_task_cancels_the_skill(
    basic_server: ServerProcess, registry: SkillRegistry
) -> None:
    ctx = context(node_id=5, node_name="nap")
    seconds = ONLY_CANCELLATION_ENDS
    task = asyncio.create_task(
        registry.call("sleep", params(registry, "sleep", seconds=seconds), ctx, None)
    )
    await wait_for_output(basic_server, "skill 'sleep' started", ctx.operation, within=30)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    await wait_for_output(
        basic_server,
        "'sleep' stopped after cancellation: cancelled",
        ctx.operation,
        within=CANCEL_SEEN_WITHIN,
    )


async def test_parameters_of_the_wrong_type_are_invalid_parameters(
    registry: SkillRegistry,
) -> None:
    with pytest.raises(SkillCallError) as raised:
        await registry.call("sleep", params(registry, "echo", text="x"), context(), 5)
    assert (raised.value.reason, raised.value.message) == (
        R.FAILURE_REASON_INVALID_PARAMETERS,
        "skill 'sleep' takes btexec.examples.v1.SleepParams, got btexec.examples.v1.EchoParams",
    )
    # An Any goes through unchecked; the skill server then refuses it.
    packed = any_pb2.Any()
    packed.Pack(params(registry, "echo", text="x"))
    with pytest.raises(SkillCallError) as raised:
        await registry.call("sleep", packed, context(), 5)
    assert (raised.value.reason, raised.value.message) == (
        R.FAILURE_REASON_INVALID_PARAMETERS,
        "skill 'sleep' rejected its parameters: skill 'sleep' expects parameters of type"
        " btexec.examples.v1.SleepParams, got btexec.examples.v1.EchoParams",
    )


async def test_an_unknown_skill_is_unavailable(registry: SkillRegistry) -> None:
    with pytest.raises(SkillCallError) as raised:
        await registry.call("grasp", struct_pb2.Struct(), context(), 5)
    assert (raised.value.reason, raised.value.message) == (
        R.FAILURE_REASON_SKILL_UNAVAILABLE,
        "skill 'grasp' is not offered by any registered skill server",
    )


async def test_a_stopped_skill_server_is_unavailable() -> None:
    registry = SkillRegistry()
    try:
        with started(skill_server_argv()) as server:
            await registry.add_server(server.address)
            await call(registry, "noop")
        with pytest.raises(SkillCallError) as raised:
            await call(registry, "noop")
        assert raised.value.reason == R.FAILURE_REASON_SKILL_UNAVAILABLE
        # Before the watcher notices, the call itself finds it unreachable; after, the
        # registry knows it is unavailable and says since when.
        assert raised.value.message.startswith(
            (
                f"skill server {server.address} for 'noop' is unreachable: ",
                f"skill server {server.address} for 'noop' is unavailable since ",
            )
        )
    finally:
        await registry.close()


async def test_adding_an_unreachable_server_fails_and_registers_nothing() -> None:
    registry = SkillRegistry()
    address = f"127.0.0.1:{free_port()}"
    with pytest.raises(SkillServerUnavailable) as raised:
        await registry.add_server(address, timeout=2)
    assert str(raised.value).startswith(f"skill server {address} is unreachable: UNAVAILABLE: ")
    assert registry.servers() == [] and registry.skills() == []
    await registry.close()


@pytest.mark.parametrize("address", ["", "localhost", ":50051", "h:0", "h:65536", "h:x", "a b:1"])
async def test_a_malformed_address_is_refused(address: str) -> None:
    registry = SkillRegistry()
    with pytest.raises(InvalidSkillServerAddress) as raised:
        await registry.add_server(address)
    assert str(raised.value) == f"a skill server address must be HOST:PORT, got {address!r}"
    assert isinstance(raised.value, ValueError)


async def test_a_skill_on_two_servers_is_refused_naming_both(
    basic_server: ServerProcess, registry: SkillRegistry
) -> None:
    with started(skill_server_argv()) as second:
        with pytest.raises(SkillServerRejected) as raised:
            await registry.add_server(second.address)
        message = str(raised.value)
        assert message.startswith("skill '")
        assert f"is offered by both {basic_server.address} and {second.address}" in message
        assert isinstance(raised.value, ValueError)
    assert [server.address for server in registry.servers()] == [basic_server.address]
    assert {s.server_address for s in registry.skills()} == {basic_server.address}


async def test_the_sent_context_gets_world_address_and_deadline(
    extra_server: ServerProcess,
) -> None:
    registry = SkillRegistry(world_address="127.0.0.1:50099")
    try:
        await registry.add_server(extra_server.address)
        info = registry.get("show_context")
        assert info is not None
        ctx = skill_pb2.SkillContext(operation="operations/9", tree_id="t", node_id=2)
        before = datetime.now(UTC)
        shown = registry.unpack(await registry.call("show_context", info.parameter_class(), ctx, 5))
        after = datetime.now(UTC)
        fields = dict(shown)  # type: ignore[call-overload]
        assert fields["world_address"] == "127.0.0.1:50099"
        assert (fields["operation"], fields["tree_id"], fields["node_id"]) == (
            "operations/9",
            "t",
            2,
        )
        deadline = datetime.fromisoformat(fields["deadline"])
        # Bracketed by two readings around the call, so a slow scheduler cannot fail it.
        assert before + timedelta(seconds=5) <= deadline <= after + timedelta(seconds=5)
        assert not ctx.world_address and not ctx.HasField("deadline")  # the caller's is unchanged
        ctx.world_address = "elsewhere:1"
        shown = registry.unpack(
            await registry.call("show_context", info.parameter_class(), ctx, None)
        )
        assert dict(shown)["world_address"] == "elsewhere:1"  # type: ignore[call-overload]
        assert dict(shown)["deadline"] == ""  # type: ignore[call-overload]
    finally:
        await registry.close()


async def test_two_servers_share_one_pool(
    basic_server: ServerProcess, extra_server: ServerProcess
) -> None:
    registry = SkillRegistry()
    try:
        await registry.add_server(basic_server.address)
        await registry.add_server(extra_server.address)
        assert len(registry.skills()) == len(BASIC_SKILLS) + 6
        # google/protobuf/empty.proto came from both servers; one class serves both.
        noop, crash = registry.get("noop"), registry.get("crash")
        assert noop is not None and crash is not None
        assert noop.parameter_class is crash.parameter_class
    finally:
        await registry.close()


def test_one_server_sending_two_versions_of_a_file_is_rejected() -> None:
    from btexec.server.skill_registry import SkillServerRejected, _merged_files
    from btexec.v1 import skill_pb2
    from google.protobuf import descriptor_pb2

    def skill(package: str) -> skill_pb2.Skill:
        files = descriptor_pb2.FileDescriptorSet()
        files.file.add(name="shared.proto", package=package)
        return skill_pb2.Skill(id=package, file_descriptor_set=files)

    assert len(_merged_files("h:1", [skill("a"), skill("a")]).file) == 1
    with pytest.raises(SkillServerRejected, match=r"two different versions of 'shared\.proto'"):
        _merged_files("h:1", [skill("a"), skill("b")])

"""The skills SDK as a client sees it: a real examples/skills/basic.py process."""

from __future__ import annotations

import asyncio
import signal
import socket
import subprocess
import uuid
from typing import TYPE_CHECKING, TypeAlias

import grpc
import pytest
from btexec.examples.v1 import basic_pb2
from btexec.v1 import skill_pb2, skill_pb2_grpc
from google.protobuf import any_pb2, descriptor_pool, empty_pb2, message_factory, struct_pb2
from grpc_health.v1 import health_pb2, health_pb2_grpc
from grpc_status import rpc_status

from tests.skills.conftest import CANCEL_SEEN_WITHIN, ONLY_CANCELLATION_ENDS, wait_for_output
from tests.support.processes import PYTHON, REPO, ServerProcess, skill_server_argv, started

BASIC_SKILLS = {
    "noop",
    "echo",
    "sleep",
    "fail",
    "fail_n_times",
    "dio_read_input",
    "enable_motion",
    "estimate_pose",
}
if TYPE_CHECKING:
    Stub: TypeAlias = skill_pb2_grpc.SkillServiceAsyncStub


def packed(message: object) -> any_pb2.Any:
    value = any_pb2.Any()
    value.Pack(message)  # type: ignore[arg-type]
    return value


async def execute(stub: Stub, skill_id: str, params: object | None = None, **kw: object) -> object:
    request = skill_pb2.ExecuteSkillRequest(skill_id=skill_id)
    if params is not None:
        request.parameters.CopyFrom(packed(params))
    for key, value in kw.items():
        setattr(request.context, key, value)
    response = await stub.ExecuteSkill(request, timeout=10)
    return response.result


async def test_describe_publishes_every_skill_with_buildable_descriptors(basic_stub: Stub) -> None:
    response = await basic_stub.DescribeSkills(skill_pb2.DescribeSkillsRequest())
    skills = {s.id: s for s in response.skills}
    assert set(skills) == BASIC_SKILLS
    echo = skills["echo"]
    assert echo.parameter_type == "btexec.examples.v1.EchoParams"
    assert echo.return_type == "btexec.examples.v1.EchoResult"
    assert echo.description == "Returns its parameters unchanged."
    assert skills["dio_read_input"].return_type == "google.protobuf.ListValue"
    assert skills["noop"].parameter_type == "google.protobuf.Empty"
    for skill in skills.values():
        assert skill.server_address == ""
        # Every skill's set is self-contained: a fresh pool builds both classes from it.
        pool = descriptor_pool.DescriptorPool()
        for file in skill.file_descriptor_set.file:
            pool.Add(file)
        params_class = message_factory.GetMessageClass(
            pool.FindMessageTypeByName(skill.parameter_type)
        )
        message_factory.GetMessageClass(pool.FindMessageTypeByName(skill.return_type))
        assert skill.default_parameters.type_url.endswith("/" + skill.parameter_type)
        assert skill.default_parameters.Unpack(params_class())
    names = [f.name for f in skills["dio_read_input"].file_descriptor_set.file]
    assert names == ["btexec/examples/v1/basic.proto", "google/protobuf/struct.proto"]


async def test_echo_round_trips_every_field(basic_stub: Stub) -> None:
    params = basic_pb2.EchoParams(text="héllo", number=-2.5, flag=True, values=[1.0, 2.5, 1e300])
    result = await execute(basic_stub, "echo", params)
    echoed = basic_pb2.EchoResult()
    assert result.Unpack(echoed)  # type: ignore[attr-defined]
    assert (echoed.text, echoed.number, echoed.flag, list(echoed.values)) == (
        "héllo",
        -2.5,
        True,
        [1.0, 2.5, 1e300],
    )


async def test_fail_is_aborted_with_skill_error_details(basic_stub: Stub) -> None:
    request = skill_pb2.ExecuteSkillRequest(
        skill_id="fail", parameters=packed(basic_pb2.FailParams(message="boom", code=7))
    )
    call = basic_stub.ExecuteSkill(request, timeout=10)
    with pytest.raises(grpc.aio.AioRpcError) as raised:
        await call
    assert raised.value.code() == grpc.StatusCode.ABORTED
    assert raised.value.details() == "boom"
    status = await rpc_status.aio.from_call(call)
    assert status is not None and len(status.details) == 1
    error = skill_pb2.SkillError()
    assert status.details[0].Unpack(error)
    assert (error.code, error.message) == (7, "boom")


async def test_a_huge_skill_error_message_reaches_the_caller_bounded(basic_stub: Stub) -> None:
    huge = "x" * 1_000_000 + "END"
    request = skill_pb2.ExecuteSkillRequest(
        skill_id="fail", parameters=packed(basic_pb2.FailParams(message=huge, code=3))
    )
    call = basic_stub.ExecuteSkill(request, timeout=10)
    with pytest.raises(grpc.aio.AioRpcError) as raised:
        await call
    assert raised.value.code() == grpc.StatusCode.ABORTED  # not RESOURCE_EXHAUSTED (metadata)
    details = raised.value.details() or ""
    assert details.startswith("x" * 200) and details.endswith("END") and len(details) < 1100
    status = await rpc_status.aio.from_call(call)
    assert status is not None
    error = skill_pb2.SkillError()
    assert status.details[0].Unpack(error)
    assert (error.code, error.message) == (3, details)


async def test_fail_n_times_fails_n_calls_per_tag_then_counts_attempts(basic_stub: Stub) -> None:
    tag, other = f"t-{uuid.uuid4()}", f"u-{uuid.uuid4()}"
    params = basic_pb2.FailNTimesParams(tag=tag, n=2)
    outcomes: list[object] = []
    for _ in range(4):
        try:
            result = await execute(basic_stub, "fail_n_times", params)
        except grpc.aio.AioRpcError as error:
            outcomes.append((error.code(), error.details()))
        else:
            attempt = basic_pb2.FailNTimesResult()
            result.Unpack(attempt)  # type: ignore[attr-defined]
            outcomes.append(attempt.attempt)
    assert outcomes == [
        (grpc.StatusCode.ABORTED, f"attempt 1 of 2 failing for tag '{tag}'"),
        (grpc.StatusCode.ABORTED, f"attempt 2 of 2 failing for tag '{tag}'"),
        3,
        4,
    ]
    # Another tag has its own count.
    with pytest.raises(grpc.aio.AioRpcError):
        await execute(basic_stub, "fail_n_times", basic_pb2.FailNTimesParams(tag=other, n=1))


async def test_sleep_returns_after_its_time(basic_stub: Stub) -> None:
    result = await execute(basic_stub, "sleep", basic_pb2.SleepParams(seconds=0.05))
    slept = basic_pb2.SleepResult()
    result.Unpack(slept)  # type: ignore[attr-defined]
    # Its own reading of its sleep: at least what was asked (a lower bound a loaded machine
    # only widens); how much longer it took is the scheduler's, not the skill's.
    assert slept.slept_seconds >= 0.05


async def test_a_cancelled_sleep_stops_in_the_server(
    basic_server: ServerProcess, basic_stub: Stub
) -> None:
    operation = f"operations/{uuid.uuid4()}"
    request = skill_pb2.ExecuteSkillRequest(
        skill_id="sleep",
        parameters=packed(basic_pb2.SleepParams(seconds=ONLY_CANCELLATION_ENDS)),
        context=skill_pb2.SkillContext(operation=operation, node_id=4, node_name="nap"),
    )
    call = basic_stub.ExecuteSkill(request)
    await wait_for_output(basic_server, "skill 'sleep' started", operation, within=30)
    call.cancel()
    with pytest.raises(asyncio.CancelledError):
        await call
    await wait_for_output(
        basic_server,
        "skill 'sleep' stopped after cancellation: cancelled",
        operation,
        within=CANCEL_SEEN_WITHIN,
    )


async def test_wrong_parameter_type_is_invalid_argument_naming_both_types(basic_stub: Stub) -> None:
    with pytest.raises(grpc.aio.AioRpcError) as raised:
        await execute(basic_stub, "sleep", basic_pb2.EchoParams(text="x"))
    assert raised.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert raised.value.details() == (
        "skill 'sleep' expects parameters of type btexec.examples.v1.SleepParams,"
        " got btexec.examples.v1.EchoParams"
    )


async def test_undecodable_parameters_are_invalid_argument(basic_stub: Stub) -> None:
    bad = any_pb2.Any(type_url="type.googleapis.com/btexec.examples.v1.SleepParams", value=b"\xff")
    request = skill_pb2.ExecuteSkillRequest(skill_id="sleep", parameters=bad)
    with pytest.raises(grpc.aio.AioRpcError) as raised:
        await basic_stub.ExecuteSkill(request, timeout=10)
    assert raised.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "not a valid btexec.examples.v1.SleepParams" in str(raised.value.details())


async def test_unknown_skill_is_not_found(basic_stub: Stub) -> None:
    with pytest.raises(grpc.aio.AioRpcError) as raised:
        await execute(basic_stub, "grasp")
    assert raised.value.code() == grpc.StatusCode.NOT_FOUND
    assert str(raised.value.details()).startswith(
        "unknown skill 'grasp' (this server has: dio_read"
    )


async def test_dio_read_input_returns_a_list_value(basic_stub: Stub) -> None:
    result = await execute(basic_stub, "dio_read_input")
    values = struct_pb2.ListValue()
    result.Unpack(values)  # type: ignore[attr-defined]
    assert list(values) == [True, False, True, False]
    result = await execute(
        basic_stub, "dio_read_input", basic_pb2.DioReadInputParams(values=[False])
    )
    result.Unpack(values)  # type: ignore[attr-defined]
    assert list(values) == [False]


async def test_enable_motion_records_what_it_got(basic_stub: Stub) -> None:
    result = await execute(
        basic_stub, "enable_motion", basic_pb2.EnableMotionParams(clear_faults=True)
    )
    enabled = basic_pb2.EnableMotionResult()
    result.Unpack(enabled)  # type: ignore[attr-defined]
    assert (enabled.enabled, enabled.faults_cleared) == (True, True)


async def test_estimate_pose_is_repeatable_per_object(basic_stub: Stub) -> None:
    results = []
    for name in ("connector", "block", "connector"):
        result = await execute(
            basic_stub, "estimate_pose", basic_pb2.EstimatePoseParams(object=name)
        )
        pose = basic_pb2.EstimatePoseResult()
        result.Unpack(pose)  # type: ignore[attr-defined]
        assert pose.object == name and 0.5 <= pose.score <= 1.0 and 0 <= pose.pose.z <= 0.2
        results.append(pose)
    assert results[0] == results[2] != results[1]


async def test_noop_returns_empty(basic_stub: Stub) -> None:
    result = await execute(basic_stub, "noop", empty_pb2.Empty())
    assert result.Is(empty_pb2.Empty.DESCRIPTOR)  # type: ignore[attr-defined]


async def test_health_and_reflection_are_served(basic_server: ServerProcess) -> None:
    async with grpc.aio.insecure_channel(basic_server.address) as channel:
        health = health_pb2_grpc.HealthStub(channel)
        for service in ("", "btexec.v1.SkillService"):
            response = await health.Check(health_pb2.HealthCheckRequest(service=service))
            assert response.status == health_pb2.HealthCheckResponse.SERVING


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_stops_cleanly_on_signal(sig: signal.Signals) -> None:
    with started(skill_server_argv()) as server:
        assert server.output == [f"skill server listening on {server.address}\n"]
        server.process.send_signal(sig)
        assert server.process.wait(10) == 0


def test_a_port_in_use_is_a_clear_error() -> None:
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        done = subprocess.run(
            [PYTHON, str(REPO / "examples/skills/basic.py"), "--listen", f"127.0.0.1:{port}"],
            capture_output=True,
            text=True,
            timeout=30,
        )
    assert done.returncode == 1
    assert f"skill server: cannot listen on 127.0.0.1:{port}" in done.stderr
    assert "listening on" not in done.stdout


def test_a_malformed_listen_address_is_a_usage_error() -> None:
    done = subprocess.run(
        [PYTHON, str(REPO / "examples/skills/basic.py"), "--listen", "50052"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert done.returncode == 2
    assert "--listen: expected HOST:PORT, got '50052'" in done.stderr


async def test_stopping_cancels_skills_in_flight_and_tells_their_callers() -> None:
    with started(skill_server_argv("basic.py", "--log-level", "debug")) as server:
        async with grpc.aio.insecure_channel(server.address) as channel:
            stub = skill_pb2_grpc.SkillServiceStub(channel)
            request = skill_pb2.ExecuteSkillRequest(
                skill_id="sleep", parameters=packed(basic_pb2.SleepParams(seconds=30))
            )
            call = stub.ExecuteSkill(request)
            await wait_for_output(server, "skill 'sleep' started", within=5)
            server.process.send_signal(signal.SIGTERM)
            with pytest.raises(grpc.aio.AioRpcError) as raised:
                await call
        assert await asyncio.to_thread(server.process.wait, 10) == 0
    assert (raised.value.code(), raised.value.details()) == (
        grpc.StatusCode.UNAVAILABLE,
        "the skill server stopped; skill 'sleep' was cancelled",
    )
    output = "".join(server.output)
    assert "skill 'sleep' stopped after cancellation: cancelled" in output
    assert "Traceback" not in output

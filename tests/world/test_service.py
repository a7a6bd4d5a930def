"""WorldService over gRPC against a real `python -m btexec.world` process."""

from __future__ import annotations

import asyncio
import math
import signal
from collections.abc import AsyncIterator, Iterator

import grpc
import pytest
from btexec.v1 import world_pb2 as pb
from btexec.v1 import world_pb2_grpc
from btexec.world.png import decode_png_size
from grpc_health.v1 import health_pb2, health_pb2_grpc

from tests.support.processes import PYTHON, ServerProcess, start_server, started

SEED = 7


def world_argv(*extra: str) -> list[str]:
    return [PYTHON, "-m", "btexec.world", "--listen", "127.0.0.1:0", "--seed", str(SEED), *extra]


@pytest.fixture(scope="module")
def world() -> Iterator[ServerProcess]:
    with started(world_argv()) as server:
        yield server


@pytest.fixture
async def stub(world: ServerProcess) -> AsyncIterator[world_pb2_grpc.WorldServiceAsyncStub]:
    async with grpc.aio.insecure_channel(world.address) as channel:
        stub = world_pb2_grpc.WorldServiceStub(channel)
        await stub.Reset(pb.ResetRequest(seed=SEED))
        yield stub


async def code_of(call: object) -> tuple[grpc.StatusCode, str]:
    with pytest.raises(grpc.aio.AioRpcError) as error:
        await call  # type: ignore[misc]
    return error.value.code(), error.value.details() or ""


def test_the_process_announces_its_address(world: ServerProcess) -> None:
    assert any(line.startswith(f"world listening on {world.address}") for line in world.output)


async def test_objects_robot_and_info(stub: world_pb2_grpc.WorldServiceAsyncStub) -> None:
    listed = await stub.ListObjects(pb.ListObjectsRequest())
    assert [o.name for o in listed.objects] == ["red_cube", "green_cube", "blue_cube"]
    assert not any(o.in_tray for o in listed.objects)
    assert listed.tray.inner_size_x > 0.2
    one = await stub.GetObject(pb.GetObjectRequest(name="green_cube"))
    assert one == listed.objects[1]
    robot = await stub.GetRobotState(pb.GetRobotStateRequest())
    assert len(robot.joints) == 7 and robot.motion_enabled and robot.gripper_opening > 0.07
    info = await stub.GetWorldInfo(pb.GetWorldInfoRequest())
    assert info.seed == SEED


async def test_unknown_object_is_not_found(stub: world_pb2_grpc.WorldServiceAsyncStub) -> None:
    code, details = await code_of(stub.GetObject(pb.GetObjectRequest(name="connector")))
    assert code == grpc.StatusCode.NOT_FOUND and "unknown object 'connector'" in details
    code, details = await code_of(stub.EstimatePose(pb.EstimatePoseRequest(object="connector")))
    assert code == grpc.StatusCode.NOT_FOUND and "red_cube" in details


async def test_pick_and_place_over_grpc(stub: world_pb2_grpc.WorldServiceAsyncStub) -> None:
    cube = (await stub.GetObject(pb.GetObjectRequest(name="blue_cube"))).pose
    tray = (await stub.ListObjects(pb.ListObjectsRequest())).tray.pose

    async def move(x: float, y: float, z: float) -> pb.MoveRobotResponse:
        return await stub.MoveRobot(pb.MoveRobotRequest(pose=pb.Pose(x=x, y=y, z=z)))

    await move(cube.x, cube.y, cube.z + 0.12)
    reached = await move(cube.x, cube.y, cube.z)
    assert reached.position_error <= 0.005
    grasped = await stub.Grasp(pb.GraspRequest())
    assert grasped.object.name == "blue_cube" and grasped.state.held_object == "blue_cube"
    io = await stub.ReadIo(pb.ReadIoRequest())
    assert io.inputs[1].name == "part_in_gripper" and io.inputs[1].value
    await move(tray.x, tray.y, tray.z + 0.2)
    await move(tray.x, tray.y, tray.z + 0.05)
    released = await stub.Release(pb.ReleaseRequest())
    assert released.object.name == "blue_cube" and released.object.in_tray
    again = await stub.GetObject(pb.GetObjectRequest(name="blue_cube"))
    assert again.in_tray and not again.held


async def test_motion_failures_have_clear_codes(stub: world_pb2_grpc.WorldServiceAsyncStub) -> None:
    far = pb.MoveRobotRequest(pose=pb.Pose(x=1.5, y=0, z=0.9))
    code, details = await code_of(stub.MoveRobot(far))
    assert code == grpc.StatusCode.OUT_OF_RANGE and "out of reach" in details
    budget = pb.MoveRobotRequest(pose=pb.Pose(x=0.3, y=0.3, z=0.8), max_steps=16)
    code, details = await code_of(stub.MoveRobot(budget))
    assert code == grpc.StatusCode.ABORTED and "step budget exhausted" in details
    code, details = await code_of(stub.MoveRobot(pb.MoveRobotRequest()))
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "needs a target" in details
    code, details = await code_of(stub.Grasp(pb.GraspRequest()))
    assert code == grpc.StatusCode.FAILED_PRECONDITION and "closed on nothing" in details


async def test_motion_enable_and_faults(stub: world_pb2_grpc.WorldServiceAsyncStub) -> None:
    await stub.SetMotionEnabled(pb.SetMotionEnabledRequest(enabled=False))
    code, details = await code_of(
        stub.MoveRobot(pb.MoveRobotRequest(pose=pb.Pose(x=0.5, y=0, z=0.9)))
    )
    assert code == grpc.StatusCode.FAILED_PRECONDITION and "motion is disabled" in details
    state = await stub.SetMotionEnabled(pb.SetMotionEnabledRequest(enabled=True))
    assert state.motion_enabled


async def test_cancelling_a_move_stops_the_arm(stub: world_pb2_grpc.WorldServiceAsyncStub) -> None:
    slow = pb.MoveRobotRequest(pose=pb.Pose(x=0.3, y=0.35, z=0.8), speed=0.01, max_steps=200_000)
    call = stub.MoveRobot(slow)
    start = (await stub.GetRobotState(pb.GetRobotStateRequest())).end_effector
    while True:  # wait until the arm is on its way
        now = (await stub.GetRobotState(pb.GetRobotStateRequest())).end_effector
        if math.dist((now.x, now.y, now.z), (start.x, start.y, start.z)) > 0.002:
            break
    call.cancel()
    with pytest.raises(asyncio.CancelledError):
        await call
    # The world is free for the next motion, and the arm did not reach the slow target.
    await stub.Step(pb.StepRequest(steps=240))
    ee = (await stub.GetRobotState(pb.GetRobotStateRequest())).end_effector
    assert math.dist((ee.x, ee.y, ee.z), (0.3, 0.35, 0.8)) > 0.05


async def test_io_bank(stub: world_pb2_grpc.WorldServiceAsyncStub) -> None:
    written = await stub.WriteOutputs(
        pb.WriteOutputsRequest(outputs=[pb.OutputValue(index=3, value=True)])
    )
    assert list(written.outputs) == [False, False, False, True, False, False, False, False]
    forced = await stub.ForceInputs(
        pb.ForceInputsRequest(inputs=[pb.InputForce(index=4, value=True)])
    )
    assert forced.inputs[4].value and forced.inputs[4].forced
    code, details = await code_of(
        stub.WriteOutputs(pb.WriteOutputsRequest(outputs=[pb.OutputValue(index=8)]))
    )
    assert code == grpc.StatusCode.INVALID_ARGUMENT and "outputs[0].index=8" in details


async def test_step_and_reset_to_a_seed(stub: world_pb2_grpc.WorldServiceAsyncStub) -> None:
    initial = await stub.ListObjects(pb.ListObjectsRequest())
    before = await stub.GetWorldInfo(pb.GetWorldInfoRequest())
    stepped = await stub.Step(pb.StepRequest(steps=100))
    assert stepped.info.step_count == before.step_count + 100
    assert stepped.info.steps_per_second > 1000
    code, _ = await code_of(stub.Step(pb.StepRequest(steps=0)))
    assert code == grpc.StatusCode.INVALID_ARGUMENT
    other = await stub.Reset(pb.ResetRequest(seed=SEED + 1))
    assert list(other.objects) != list(initial.objects)
    same = await stub.Reset(pb.ResetRequest(seed=SEED))
    assert [o.SerializeToString() for o in same.objects] == [
        o.SerializeToString() for o in initial.objects
    ]


async def test_snapshot_and_perception(stub: world_pb2_grpc.WorldServiceAsyncStub) -> None:
    image = await stub.RenderSnapshot(pb.RenderSnapshotRequest(width=160, height=120))
    assert decode_png_size(image.png) == (160, 120) and image.camera == pb.CAMERA_SCENE
    code, _ = await code_of(stub.RenderSnapshot(pb.RenderSnapshotRequest(width=5000)))
    assert code == grpc.StatusCode.INVALID_ARGUMENT
    estimate = await stub.EstimatePose(pb.EstimatePoseRequest(object="green_cube"))
    truth = (await stub.GetObject(pb.GetObjectRequest(name="green_cube"))).pose
    assert 0.0 <= estimate.score <= 1.0
    assert math.dist((estimate.pose.x, estimate.pose.y), (truth.x, truth.y)) < 0.1


async def test_health_and_reflection(world: ServerProcess) -> None:
    async with grpc.aio.insecure_channel(world.address) as channel:
        health = health_pb2_grpc.HealthStub(channel)
        reply = await health.Check(health_pb2.HealthCheckRequest(service="btexec.v1.WorldService"))
        assert reply.status == health_pb2.HealthCheckResponse.SERVING
        from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

        reflect = reflection_pb2_grpc.ServerReflectionStub(channel)
        request = reflection_pb2.ServerReflectionRequest(list_services="")
        async for answer in reflect.ServerReflectionInfo(iter([request])):
            names = {s.name for s in answer.list_services_response.service}
            assert "btexec.v1.WorldService" in names
            break


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_stops_cleanly_on_a_signal(sig: signal.Signals) -> None:
    server = start_server(world_argv())
    try:
        server.process.send_signal(sig)
        assert server.process.wait(10) == 0
    finally:
        server.stop()


def test_bad_flags_are_refused_with_a_message() -> None:
    import subprocess

    done = subprocess.run(
        [PYTHON, "-m", "btexec.world", "--listen", "nowhere"],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert done.returncode == 2 and "--listen must be HOST:PORT" in done.stderr

"""The robot skill server (examples/skills/robot.py) against a real world process.

The skills are called the way the executive calls them: SkillService.ExecuteSkill with the
world's address in the call's context.
"""

from __future__ import annotations

import math
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass
from pathlib import Path

import grpc
import pytest
from btexec.examples.v1 import robot_pb2
from btexec.v1 import skill_pb2, skill_pb2_grpc, world_pb2, world_pb2_grpc
from btexec.world.png import decode_png_size
from google.protobuf import any_pb2, empty_pb2, struct_pb2
from google.protobuf.message import Message
from grpc_status import rpc_status

from tests.support.processes import PYTHON, ServerProcess, skill_server_argv, started

SEED = 0


@pytest.fixture(scope="module")
def world_process() -> Iterator[ServerProcess]:
    argv = [PYTHON, "-m", "btexec.world", "--listen", "127.0.0.1:0", "--seed", str(SEED)]
    with started(argv) as server:
        yield server


@pytest.fixture(scope="module")
def robot_process() -> Iterator[ServerProcess]:
    with started(skill_server_argv("robot.py")) as server:
        yield server


@dataclass
class Cell:
    skills: skill_pb2_grpc.SkillServiceAsyncStub
    world: world_pb2_grpc.WorldServiceAsyncStub
    world_address: str

    async def run(
        self, skill_id: str, params: Message, returns: type[Message], world: str | None = None
    ) -> Message:
        packed = any_pb2.Any()
        packed.Pack(params)
        context = skill_pb2.SkillContext(
            operation="operations/test",
            world_address=self.world_address if world is None else world,
        )
        reply = await self.skills.ExecuteSkill(
            skill_pb2.ExecuteSkillRequest(skill_id=skill_id, parameters=packed, context=context)
        )
        result = returns()
        assert reply.result.Unpack(result), reply.result.type_url
        return result

    async def failure(
        self, skill_id: str, params: Message, world: str | None = None
    ) -> skill_pb2.SkillError:
        """The SkillError of a call that must fail."""
        with pytest.raises(grpc.aio.AioRpcError) as raised:
            await self.run(skill_id, params, empty_pb2.Empty, world)
        assert raised.value.code() == grpc.StatusCode.ABORTED, raised.value.details()
        status = rpc_status.from_call(raised.value)
        assert status is not None and len(status.details) == 1
        error = skill_pb2.SkillError()
        assert status.details[0].Unpack(error)
        return error


@pytest.fixture
async def cell(world_process: ServerProcess, robot_process: ServerProcess) -> AsyncIterator[Cell]:
    async with (
        grpc.aio.insecure_channel(world_process.address) as world_channel,
        grpc.aio.insecure_channel(robot_process.address) as skill_channel,
    ):
        world = world_pb2_grpc.WorldServiceStub(world_channel)
        await world.Reset(world_pb2.ResetRequest(seed=SEED))
        yield Cell(skill_pb2_grpc.SkillServiceStub(skill_channel), world, world_process.address)


def dist(a: world_pb2.Pose, b: tuple[float, float, float]) -> float:
    return math.dist((a.x, a.y, a.z), b)


async def test_the_server_offers_the_robot_skills(cell: Cell) -> None:
    described = await cell.skills.DescribeSkills(skill_pb2.DescribeSkillsRequest())
    assert {s.id for s in described.skills} == {
        "move_to_pose",
        "move_joints",
        "grasp",
        "release",
        "estimate_pose",
        "dio_read_input",
        "enable_motion",
        "snapshot",
    }


async def test_perceive_pick_and_place_with_skills(cell: Cell) -> None:
    find = robot_pb2.ObjectPoseParams(object="red_cube")
    first = await cell.run("estimate_pose", find, robot_pb2.ObjectPoseEstimate)
    assert isinstance(first, robot_pb2.ObjectPoseEstimate)
    assert first.score < 0.75  # seen from home, far off the camera's axis
    # Look again from above the rough estimate: a much better score.
    look = robot_pb2.MoveToPoseParams(pose=first.pose, offset_z=0.25)
    await cell.run("move_to_pose", look, robot_pb2.MoveResult)
    seen = await cell.run("estimate_pose", find, robot_pb2.ObjectPoseEstimate)
    assert isinstance(seen, robot_pb2.ObjectPoseEstimate)
    assert seen.score > 0.9 and not seen.in_tray
    for offset in (0.12, 0.0):
        moved = await cell.run(
            "move_to_pose",
            robot_pb2.MoveToPoseParams(pose=seen.pose, offset_z=offset),
            robot_pb2.MoveResult,
        )
        assert isinstance(moved, robot_pb2.MoveResult) and moved.error <= 0.005
    grasped = await cell.run("grasp", robot_pb2.GraspParams(), robot_pb2.GraspResult)
    assert isinstance(grasped, robot_pb2.GraspResult) and grasped.object == "red_cube"
    tray = (await cell.world.ListObjects(world_pb2.ListObjectsRequest())).tray.pose
    for z in (tray.z + 0.2, tray.z + 0.05):
        above = world_pb2.Pose(x=tray.x, y=tray.y, z=z)
        await cell.run("move_to_pose", robot_pb2.MoveToPoseParams(pose=above), robot_pb2.MoveResult)
    released = await cell.run("release", robot_pb2.ReleaseParams(), robot_pb2.ReleaseResult)
    assert isinstance(released, robot_pb2.ReleaseResult)
    assert released.object == "red_cube" and released.in_tray
    truth = await cell.world.GetObject(world_pb2.GetObjectRequest(name="red_cube"))
    assert truth.in_tray


async def test_move_to_pose_aligns_the_gripper_with_the_pose_yaw(cell: Cell) -> None:
    yaw = 0.4  # radians; the gripper turns the same way (modulo a quarter turn)
    cube = world_pb2.Pose(
        x=0.5,
        y=0.0,
        z=0.8,
        orientation=world_pb2.Quaternion(z=math.sin(yaw / 2), w=math.cos(yaw / 2)),
    )
    moved = await cell.run(
        "move_to_pose", robot_pb2.MoveToPoseParams(pose=cube), robot_pb2.MoveResult
    )
    assert isinstance(moved, robot_pb2.MoveResult)
    q = moved.end_effector.orientation
    assert q.x == pytest.approx(math.cos(yaw / 2), abs=0.02)
    assert q.y == pytest.approx(math.sin(yaw / 2), abs=0.02)


async def test_survey_pose_sees_every_object_well(cell: Cell) -> None:
    await cell.run(
        "move_joints", robot_pb2.MoveJointsParams(named_pose="survey"), robot_pb2.MoveResult
    )
    for name in ("red_cube", "green_cube", "blue_cube"):
        seen = await cell.run(
            "estimate_pose", robot_pb2.ObjectPoseParams(object=name), robot_pb2.ObjectPoseEstimate
        )
        assert isinstance(seen, robot_pb2.ObjectPoseEstimate) and seen.score > 0.75, name


async def test_unreachable_pose_is_a_skill_error(cell: Cell) -> None:
    far = robot_pb2.MoveToPoseParams(pose=world_pb2.Pose(x=1.5, y=0.0, z=0.9))
    error = await cell.failure("move_to_pose", far)
    assert error.code == grpc.StatusCode.OUT_OF_RANGE.value[0]
    assert error.message.startswith("MoveRobot failed (OUT_OF_RANGE): pose (1.500, 0.000")
    assert "out of reach" in error.message


async def test_grasp_with_nothing_between_the_fingers_is_a_skill_error(cell: Cell) -> None:
    error = await cell.failure("grasp", robot_pb2.GraspParams())
    assert error.code == grpc.StatusCode.FAILED_PRECONDITION.value[0]
    assert "Grasp failed (FAILED_PRECONDITION): grasp closed on nothing" in error.message


async def test_unknown_object_is_a_skill_error(cell: Cell) -> None:
    error = await cell.failure("estimate_pose", robot_pb2.ObjectPoseParams(object="connector"))
    assert error.code == grpc.StatusCode.NOT_FOUND.value[0]
    assert "unknown object 'connector'; the world has: blue_cube" in error.message


async def test_bad_parameters_are_skill_errors(cell: Cell) -> None:
    error = await cell.failure("move_joints", robot_pb2.MoveJointsParams(named_pose="dance"))
    assert error.code == 2 and "unknown named_pose 'dance' (known: home, survey)" in error.message
    error = await cell.failure("move_to_pose", robot_pb2.MoveToPoseParams())
    assert error.message == "move_to_pose needs a pose"
    short = robot_pb2.MoveJointsParams(positions=[0.0] * 3)
    error = await cell.failure("move_joints", short)
    assert "INVALID_ARGUMENT" in error.message and "7 values" in error.message


async def test_missing_or_unreachable_world_is_a_skill_error(cell: Cell) -> None:
    error = await cell.failure("dio_read_input", empty_pb2.Empty(), world="")
    assert error.code == 1001 and "no world address" in error.message
    error = await cell.failure("dio_read_input", empty_pb2.Empty(), world="127.0.0.1:1")
    assert error.code == grpc.StatusCode.UNAVAILABLE.value[0]
    assert "the world at 127.0.0.1:1 is unreachable" in error.message


async def test_cancelling_a_move_skill_stops_the_arm(cell: Cell) -> None:
    target = (0.3, 0.35, 0.8)
    slow = robot_pb2.MoveToPoseParams(
        pose=world_pb2.Pose(x=target[0], y=target[1], z=target[2]), speed=0.01, max_steps=200_000
    )
    packed = any_pb2.Any()
    packed.Pack(slow)
    call = cell.skills.ExecuteSkill(
        skill_pb2.ExecuteSkillRequest(
            skill_id="move_to_pose",
            parameters=packed,
            context=skill_pb2.SkillContext(world_address=cell.world_address),
        )
    )
    start = (await cell.world.GetRobotState(world_pb2.GetRobotStateRequest())).end_effector
    while True:  # until the arm is on its way
        now = (await cell.world.GetRobotState(world_pb2.GetRobotStateRequest())).end_effector
        if dist(now, (start.x, start.y, start.z)) > 0.002:
            break
    call.cancel()
    # A stopped move frees the world for the next motion (a running one would refuse it after
    # half a second), and the arm stays short of the slow move's target.
    await cell.world.Step(world_pb2.StepRequest(steps=480))
    ee = (await cell.world.GetRobotState(world_pb2.GetRobotStateRequest())).end_effector
    assert dist(ee, target) > 0.05


async def test_dio_read_input_returns_the_inputs_as_a_list(cell: Cell) -> None:
    values = await cell.run("dio_read_input", empty_pb2.Empty(), struct_pb2.ListValue)
    assert isinstance(values, struct_pb2.ListValue)
    assert [v.bool_value for v in values.values] == [True, False, True] + [False] * 5
    await cell.world.ForceInputs(
        world_pb2.ForceInputsRequest(inputs=[world_pb2.InputForce(index=0, value=False)])
    )
    values = await cell.run("dio_read_input", empty_pb2.Empty(), struct_pb2.ListValue)
    assert isinstance(values, struct_pb2.ListValue) and not values.values[0].bool_value


async def test_enable_motion_clears_a_fault(cell: Cell) -> None:
    short = robot_pb2.MoveToPoseParams(pose=world_pb2.Pose(x=0.3, y=0.3, z=0.8), max_steps=16)
    error = await cell.failure("move_to_pose", short)
    assert error.code == grpc.StatusCode.ABORTED.value[0] and "step budget" in error.message
    await cell.world.SetMotionEnabled(world_pb2.SetMotionEnabledRequest(enabled=False))
    result = await cell.run(
        "enable_motion",
        robot_pb2.MotionEnableParams(clear_faults=True),
        robot_pb2.MotionEnableResult,
    )
    assert isinstance(result, robot_pb2.MotionEnableResult)
    assert result.enabled and result.faults_cleared and "step budget" in result.cleared_fault
    state = await cell.world.GetRobotState(world_pb2.GetRobotStateRequest())
    assert state.motion_enabled and state.fault == ""


async def test_snapshot_returns_or_writes_a_png(cell: Cell, tmp_path: Path) -> None:
    inline = await cell.run(
        "snapshot", robot_pb2.SnapshotParams(width=64, height=48), robot_pb2.SnapshotResult
    )
    assert isinstance(inline, robot_pb2.SnapshotResult)
    assert decode_png_size(inline.png) == (64, 48) and inline.byte_size == len(inline.png)
    target = tmp_path / "shots" / "before.png"
    written = await cell.run(
        "snapshot", robot_pb2.SnapshotParams(path=str(target)), robot_pb2.SnapshotResult
    )
    assert isinstance(written, robot_pb2.SnapshotResult)
    assert not written.png and written.path == str(target.resolve())
    assert decode_png_size(target.read_bytes()) == (320, 240)
    assert written.byte_size == target.stat().st_size

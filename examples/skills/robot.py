"""The robot skill server: skills that act on the PyBullet world through WorldService.

.venv/bin/python examples/skills/robot.py --listen 127.0.0.1:50053

Each skill reaches the world named in its call's context (the executive passes its own
WorldService, or the one it was pointed at). Moves are bounded by the world's step budget and
fail with the world's reason (unreachable pose, budget exhausted); cancelling a skill cancels
its world call, which stops the arm where it is.
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

from btexec.examples.v1 import robot_pb2
from btexec.skills import SkillContext, SkillError, main, skill
from btexec.skills.world_client import time_left, world_for
from btexec.v1 import world_pb2
from google.protobuf import empty_pb2, struct_pb2

NAMED_POSES: dict[str, tuple[float, ...]] = {
    # The world's start pose: the wrist camera looks down at the table's near half.
    "home": (0.0, -0.4, 0.0, -2.2, 0.0, 1.8, 0.785),
    # Higher over the objects, every one of them in the wrist camera's view.
    "survey": (-0.0649, -0.0448, -0.0893, -1.3457, -0.0042, 1.3009, 0.6302),
}

# Skill error codes of this server (a world failure carries its gRPC status number instead).
BAD_PARAMETERS = 2


def yaw_of(q: world_pb2.Quaternion) -> float:
    """The rotation about world z of an orientation (0 for an unset one)."""
    if (q.x, q.y, q.z, q.w) == (0.0, 0.0, 0.0, 0.0):
        return 0.0
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def top_down(yaw: float) -> world_pb2.Quaternion:
    """The gripper pointing down, turned by yaw modulo 90 degrees (a cube looks the same every
    quarter turn, and the smallest turn keeps the wrist far from its limits)."""
    quarter = math.pi / 2
    yaw = (yaw + quarter / 2) % quarter - quarter / 2
    return world_pb2.Quaternion(x=math.cos(yaw / 2), y=math.sin(yaw / 2), z=0.0, w=0.0)


@skill(parameters=robot_pb2.MoveToPoseParams, returns=robot_pb2.MoveResult)
async def move_to_pose(
    params: robot_pb2.MoveToPoseParams, context: SkillContext
) -> robot_pb2.MoveResult:
    """Moves the gripper to a pose (plus offset_z), pointing down and aligned with its yaw."""
    if not params.HasField("pose"):
        raise SkillError("move_to_pose needs a pose", code=BAD_PARAMETERS)
    target = world_pb2.Pose()
    target.CopyFrom(params.pose)
    target.z += params.offset_z
    if not params.exact_orientation:
        target.orientation.CopyFrom(top_down(yaw_of(params.pose.orientation)))
    moved = await world_for(context).move_to(
        target,
        tolerance=params.tolerance,
        max_steps=params.max_steps,
        speed=params.speed,
        timeout=time_left(context),
    )
    return robot_pb2.MoveResult(
        end_effector=moved.state.end_effector, steps=moved.steps, error=moved.position_error
    )


@skill(parameters=robot_pb2.MoveJointsParams, returns=robot_pb2.MoveResult)
async def move_joints(
    params: robot_pb2.MoveJointsParams, context: SkillContext
) -> robot_pb2.MoveResult:
    """Moves the arm to seven joint positions, or to a named pose ("home", "survey")."""
    if params.positions:
        positions: tuple[float, ...] = tuple(params.positions)
    elif params.named_pose:
        if params.named_pose not in NAMED_POSES:
            known = ", ".join(sorted(NAMED_POSES))
            raise SkillError(
                f"unknown named_pose {params.named_pose!r} (known: {known})", code=BAD_PARAMETERS
            )
        positions = NAMED_POSES[params.named_pose]
    else:
        raise SkillError("move_joints needs positions or a named_pose", code=BAD_PARAMETERS)
    moved = await world_for(context).move_joints(
        positions,
        tolerance=params.tolerance,
        max_steps=params.max_steps,
        speed=params.speed,
        timeout=time_left(context),
    )
    return robot_pb2.MoveResult(
        end_effector=moved.state.end_effector, steps=moved.steps, error=moved.orientation_error
    )


@skill(parameters=robot_pb2.GraspParams, returns=robot_pb2.GraspResult)
async def grasp(params: robot_pb2.GraspParams, context: SkillContext) -> robot_pb2.GraspResult:
    """Closes the gripper; fails if nothing is between the fingers."""
    grasped = await world_for(context).grasp(params.force, timeout=time_left(context))
    return robot_pb2.GraspResult(object=grasped.object.name, object_pose=grasped.object.pose)


@skill(parameters=robot_pb2.ReleaseParams, returns=robot_pb2.ReleaseResult)
async def release(
    params: robot_pb2.ReleaseParams, context: SkillContext
) -> robot_pb2.ReleaseResult:
    """Opens the gripper; the held object drops and settles."""
    released = await world_for(context).release(timeout=time_left(context))
    return robot_pb2.ReleaseResult(
        object=released.object.name,
        object_pose=released.object.pose,
        in_tray=released.object.in_tray,
    )


@skill(parameters=robot_pb2.ObjectPoseParams, returns=robot_pb2.ObjectPoseEstimate)
async def estimate_pose(
    params: robot_pb2.ObjectPoseParams, context: SkillContext
) -> robot_pb2.ObjectPoseEstimate:
    """Estimates an object's pose with a score (low off-axis, far away or occluded)."""
    if not params.object:
        raise SkillError("estimate_pose needs an object name", code=BAD_PARAMETERS)
    seen = await world_for(context).estimate_pose(
        params.object, params.camera, timeout=time_left(context)
    )
    return robot_pb2.ObjectPoseEstimate(
        object=seen.object, pose=seen.pose, score=seen.score, in_tray=seen.in_tray
    )


@skill(returns=struct_pb2.ListValue)
async def dio_read_input(params: empty_pb2.Empty, context: SkillContext) -> struct_pb2.ListValue:
    """Reads the world's digital inputs as booleans (result[0] is input 0, safety_ok)."""
    io = await world_for(context).read_io(timeout=time_left(context))
    values = struct_pb2.ListValue()
    values.extend([i.value for i in io.inputs])
    return values


@skill(parameters=robot_pb2.MotionEnableParams, returns=robot_pb2.MotionEnableResult)
async def enable_motion(
    params: robot_pb2.MotionEnableParams, context: SkillContext
) -> robot_pb2.MotionEnableResult:
    """Enables robot motion, clearing the latched fault first if asked."""
    world = world_for(context)
    cleared = ""
    if params.clear_faults:  # only then is the fault worth reading first
        cleared = (await world.robot_state(timeout=time_left(context))).fault
    after = await world.set_motion_enabled(True, params.clear_faults, timeout=time_left(context))
    return robot_pb2.MotionEnableResult(
        enabled=after.motion_enabled, faults_cleared=params.clear_faults, cleared_fault=cleared
    )


@skill(parameters=robot_pb2.SnapshotParams, returns=robot_pb2.SnapshotResult)
async def snapshot(
    params: robot_pb2.SnapshotParams, context: SkillContext
) -> robot_pb2.SnapshotResult:
    """Renders a PNG of the scene; with `path`, writes it there and returns only the path."""
    image = await world_for(context).snapshot(
        params.width, params.height, params.camera, timeout=time_left(context)
    )
    result = robot_pb2.SnapshotResult(
        width=image.width, height=image.height, byte_size=len(image.png)
    )
    if params.path:
        result.path = await asyncio.to_thread(_write, Path(params.path), image.png)
    else:
        result.png = image.png
    return result


def _write(path: Path, data: bytes) -> str:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    except OSError as error:
        raise SkillError(f"cannot write the snapshot to {path}: {error}", code=3) from None
    return str(path.resolve())


SKILLS = [
    move_to_pose,
    move_joints,
    grasp,
    release,
    estimate_pose,
    dio_read_input,
    enable_motion,
    snapshot,
]


if __name__ == "__main__":
    main(SKILLS)

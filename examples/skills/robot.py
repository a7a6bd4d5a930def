"""The robot skill server: skills that act on the PyBullet world through WorldService.

.venv/bin/python examples/skills/robot.py --listen 127.0.0.1:50053

Each skill reaches the world named in its call's context (the executive passes its own
WorldService, or the one it was pointed at). Moves are bounded by the world's step budget and
fail with the world's reason (unreachable pose, budget exhausted); cancelling a skill cancels
its world call, which stops the arm where it is.

Error codes (declared, so `btexec skills` and the client's help list them; a tree recovers by
them, docs/recovery.md): GRIPPER_JAMMED 2101 (grasp, release), OBJECT_NOT_FOUND 2202
(estimate_pose), MOTION_BLOCKED 2303 (moves refused by the world: motion disabled, input 0
safety_ok off), BAD_PARAMETERS 2. Other world failures keep their gRPC status number.

Equipment (declared, so the executive reserves it around each call, docs/resources.md): the
moves, grasp, release and enable_motion need slot `arm` (the world runs one motion at a time;
grasp and release step it too), grasp and release also `gripper`; estimate_pose and snapshot
look through slot `camera`, shared (read-only: several at once, and alongside a move).

Fault drills: started with --fault-injection the server also offers `inject_fault` (a Struct
{skill, code, times, after}): after `after` calls, the next `times` calls of that skill fail
with that declared code; and `stall` / `unstall` (a Struct {skill}): from `stall` until
`unstall`, calls of that skill wait before they act (holding their resources, as a slow or
stuck device would), so a drill can hold the arm for as long as it needs.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import sys
from pathlib import Path
from typing import Any

import grpc
from btexec.examples.v1 import robot_pb2
from btexec.skills import ErrorCode, Resource, SkillContext, SkillError, main, skill
from btexec.skills.world_client import WorldCallError, time_left, world_for
from btexec.v1 import world_pb2
from google.protobuf import empty_pb2, struct_pb2

NAMED_POSES: dict[str, tuple[float, ...]] = {
    # The world's start pose: the wrist camera looks down at the table's near half.
    "home": (0.0, -0.4, 0.0, -2.2, 0.0, 1.8, 0.785),
    # Higher over the objects, every one of them in the wrist camera's view.
    "survey": (-0.0649, -0.0448, -0.0893, -1.3457, -0.0042, 1.3009, 0.6302),
}

# Skill error codes of this server (another world failure carries its gRPC status number).
BAD_PARAMETERS = 2
BAD_PARAMETERS_ERROR = ErrorCode(
    BAD_PARAMETERS, "BAD_PARAMETERS", "The parameters are missing or invalid."
)
GRIPPER_JAMMED = ErrorCode(
    2101,
    "GRIPPER_JAMMED",
    "The gripper jaws stuck and did not reach their position; open the gripper and re-home "
    "the arm, then try again.",
)
OBJECT_NOT_FOUND = ErrorCode(
    2202,
    "OBJECT_NOT_FOUND",
    "The camera did not find the object; move to the survey pose and look again.",
)
MOTION_BLOCKED = ErrorCode(
    2303,
    "MOTION_BLOCKED",
    "The world refused the move: robot motion is disabled or input 0 (safety_ok) is off; "
    "clear it (enable_motion) before moving.",
)
MOVE_ERRORS = (MOTION_BLOCKED, BAD_PARAMETERS_ERROR)

# The equipment the skills hold for their whole call (bound by Tasks to the cell's resources).
ARM = Resource("arm", description="moves it (the world runs one motion at a time)")
GRIPPER = Resource("gripper", description="opens or closes it")
CAMERA = Resource("camera", shared=True, description="looks through it (read-only)")

# Armed faults (--fault-injection): skill name -> codes its next calls fail with.
_faults: dict[str, list[int]] = {}


# Stalled skills (--fault-injection): skill name -> the gate its calls wait at until unstall.
_stalls: dict[str, asyncio.Event] = {}


async def _injected(name: str) -> None:
    """Wait while the skill is stalled, then raise the next fault armed for it, if any."""
    gate = _stalls.get(name)
    if gate is not None:
        await gate.wait()
    armed = _faults.get(name)
    if armed:
        code = armed.pop(0)
        if code:  # 0: a call let through (inject_fault's `after`)
            raise SkillError(f"injected fault {code} in {name}", code)


async def _moving(call: Any) -> Any:
    """A world move; a move the world refuses (motion disabled, safety off) is MOTION_BLOCKED."""
    try:
        return await call
    except WorldCallError as error:
        if error.status == grpc.StatusCode.FAILED_PRECONDITION:
            raise MOTION_BLOCKED(error.message) from None
        raise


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


@skill(
    parameters=robot_pb2.MoveToPoseParams,
    returns=robot_pb2.MoveResult,
    errors=MOVE_ERRORS,
    resources=[ARM],
)
async def move_to_pose(
    params: robot_pb2.MoveToPoseParams, context: SkillContext
) -> robot_pb2.MoveResult:
    """Moves the gripper to a pose (plus offset_z), pointing down and aligned with its yaw."""
    await _injected("move_to_pose")
    if not params.HasField("pose"):
        raise SkillError("move_to_pose needs a pose", code=BAD_PARAMETERS)
    target = world_pb2.Pose()
    target.CopyFrom(params.pose)
    target.z += params.offset_z
    if not params.exact_orientation:
        target.orientation.CopyFrom(top_down(yaw_of(params.pose.orientation)))
    moved = await _moving(
        world_for(context).move_to(
            target,
            tolerance=params.tolerance,
            max_steps=params.max_steps,
            speed=params.speed,
            timeout=time_left(context),
        )
    )
    return robot_pb2.MoveResult(
        end_effector=moved.state.end_effector, steps=moved.steps, error=moved.position_error
    )


@skill(
    parameters=robot_pb2.MoveJointsParams,
    returns=robot_pb2.MoveResult,
    errors=MOVE_ERRORS,
    resources=[ARM],
)
async def move_joints(
    params: robot_pb2.MoveJointsParams, context: SkillContext
) -> robot_pb2.MoveResult:
    """Moves the arm to seven joint positions, or to a named pose ("home", "survey")."""
    await _injected("move_joints")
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
    moved = await _moving(
        world_for(context).move_joints(
            positions,
            tolerance=params.tolerance,
            max_steps=params.max_steps,
            speed=params.speed,
            timeout=time_left(context),
        )
    )
    return robot_pb2.MoveResult(
        end_effector=moved.state.end_effector, steps=moved.steps, error=moved.orientation_error
    )


@skill(
    parameters=robot_pb2.GraspParams,
    returns=robot_pb2.GraspResult,
    errors=[GRIPPER_JAMMED],
    resources=[ARM, GRIPPER],
)
async def grasp(params: robot_pb2.GraspParams, context: SkillContext) -> robot_pb2.GraspResult:
    """Closes the gripper; fails if nothing is between the fingers."""
    await _injected("grasp")
    grasped = await world_for(context).grasp(params.force, timeout=time_left(context))
    return robot_pb2.GraspResult(object=grasped.object.name, object_pose=grasped.object.pose)


@skill(
    parameters=robot_pb2.ReleaseParams,
    returns=robot_pb2.ReleaseResult,
    errors=[GRIPPER_JAMMED, MOTION_BLOCKED],
    resources=[ARM, GRIPPER],
)
async def release(
    params: robot_pb2.ReleaseParams, context: SkillContext
) -> robot_pb2.ReleaseResult:
    """Opens the gripper; the held object drops and settles."""
    await _injected("release")
    released = await _moving(world_for(context).release(timeout=time_left(context)))
    return robot_pb2.ReleaseResult(
        object=released.object.name,
        object_pose=released.object.pose,
        in_tray=released.object.in_tray,
    )


@skill(
    parameters=robot_pb2.ObjectPoseParams,
    returns=robot_pb2.ObjectPoseEstimate,
    errors=[OBJECT_NOT_FOUND, BAD_PARAMETERS_ERROR],
    resources=[CAMERA],
)
async def estimate_pose(
    params: robot_pb2.ObjectPoseParams, context: SkillContext
) -> robot_pb2.ObjectPoseEstimate:
    """Estimates an object's pose with a score (low off-axis, far away or occluded)."""
    await _injected("estimate_pose")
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


@skill(
    parameters=robot_pb2.MotionEnableParams,
    returns=robot_pb2.MotionEnableResult,
    resources=[ARM],
)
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


@skill(parameters=robot_pb2.SnapshotParams, returns=robot_pb2.SnapshotResult, resources=[CAMERA])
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


@skill(parameters=struct_pb2.Struct, errors=[BAD_PARAMETERS_ERROR])
async def inject_fault(params: struct_pb2.Struct, context: SkillContext) -> empty_pb2.Empty:
    """Fault drills: after `after` (default 0) more calls, the next `times` (default 1)
    calls of `skill` fail with `code`, one of the codes it declares. Offered only with
    --fault-injection."""
    fields = dict(params.items())
    name, code = fields.get("skill"), fields.get("code")
    times, after = fields.get("times", 1.0), fields.get("after", 0.0)
    target = next((s for s in SKILLS if s.name == name), None)
    if target is None:
        raise SkillError(f"inject_fault: unknown skill {name!r}", BAD_PARAMETERS)
    declared = {error.code for error in target.errors}
    if not isinstance(code, float) or int(code) not in declared:
        raise SkillError(
            f"inject_fault: {name} declares codes {sorted(declared)}, not {code!r}", BAD_PARAMETERS
        )
    if not isinstance(times, float) or times < 1 or times != int(times):
        raise SkillError(
            f"inject_fault: times must be a whole number >= 1, not {times!r}", BAD_PARAMETERS
        )
    if not isinstance(after, float) or after < 0 or after != int(after):
        raise SkillError(
            f"inject_fault: after must be a whole number >= 0, not {after!r}", BAD_PARAMETERS
        )
    _faults.setdefault(str(name), []).extend([0] * int(after) + [int(code)] * int(times))
    return empty_pb2.Empty()


def _stalled_skill(params: struct_pb2.Struct, drill: str) -> str:
    name = dict(params.items()).get("skill")
    if not any(s.name == name for s in SKILLS):
        raise SkillError(f"{drill}: unknown skill {name!r}", BAD_PARAMETERS)
    return str(name)


@skill(parameters=struct_pb2.Struct, errors=[BAD_PARAMETERS_ERROR])
async def stall(params: struct_pb2.Struct, context: SkillContext) -> empty_pb2.Empty:
    """Fault drills: calls of `skill` wait (holding their resources) until unstall. Offered
    only with --fault-injection."""
    name = _stalled_skill(params, "stall")
    _stalls.setdefault(name, asyncio.Event())
    return empty_pb2.Empty()


@skill(parameters=struct_pb2.Struct, errors=[BAD_PARAMETERS_ERROR])
async def unstall(params: struct_pb2.Struct, context: SkillContext) -> empty_pb2.Empty:
    """Fault drills: the calls of `skill` waiting since stall go on, and new ones no longer
    wait. Offered only with --fault-injection."""
    gate = _stalls.pop(_stalled_skill(params, "unstall"), None)
    if gate is not None:
        gate.set()
    return empty_pb2.Empty()


DRILLS = [inject_fault, stall, unstall]


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description="The robot skill server.")
    parser.add_argument(
        "--fault-injection",
        action="store_true",
        help="also offer inject_fault, to drill recoveries (never on a real cell)",
    )
    return parser


if __name__ == "__main__":
    drills = "--fault-injection" in sys.argv[1:]
    main([*SKILLS, *DRILLS] if drills else SKILLS, parser=_parser())

"""The PyBullet robot cell: a table, a Franka Panda, three cubes and a tray.

A Scene is not thread-safe: exactly one thread (the WorldActor's) calls it. Quick calls return
their answer; calls that advance simulated time (moves, grasp, release, step, settle) are
*motions*: generators that yield after every chunk of steps and return their answer at the end,
so the actor can serve other calls, pace, or cancel (`close()`) between chunks. Nothing moves
between calls, so the same seed and the same calls give the same poses, bit for bit.

The Scene owns the state and the stepping; the cell's constants are in layout, the Panda in
arm, motions and move limits in motion, the grasp in gripper, the I/O bank in io_bank, the
cameras in camera and pose estimation in perception. Names other code imports from here
(STEP_HZ, HOME, TABLE_TOP, Motion, run_to_end, ...) are re-exported.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable, Sequence
from typing import Any

import pybullet
import pybullet_data
from btexec.v1 import world_pb2 as pb
from btexec.world.arm import Arm
from btexec.world.camera import camera_model, render
from btexec.world.errors import ErrorKind, WorldError
from btexec.world.geometry import angle_between, finite, quat, target_orientation, to_pose
from btexec.world.gripper import attach, between_fingers, nearest_object
from btexec.world.io_bank import IoBank
from btexec.world.layout import (
    ARM_JOINTS,
    CHUNK_STEPS,
    CUBE_SCALE,
    CUBE_SIZE,
    FINGER_OPEN,
    HOME,
    OBJECTS,
    STEP_HZ,
    TABLE_TOP,
    TRAY_INNER,
    TRAY_SCALE,
    TRAY_WALL,
    TRAY_XY,
    in_tray,
)
from btexec.world.motion import (
    DEFAULT_JOINT_TOLERANCE,
    DEFAULT_TOLERANCE,
    MAX_STEPS,
    ORIENTATION_TOLERANCE,
    REACH_TOLERANCE,
    SETTLED_SPEED,
    Motion,
    run_to_end,
    speed_factor,
    step_budget,
)
from btexec.world.perception import estimate_pose

__all__ = ["HOME", "STEP_HZ", "TABLE_TOP", "Motion", "Scene", "run_to_end", "target_orientation"]


class Scene:
    """One PyBullet DIRECT client holding the cell. Call it from one thread only."""

    def __init__(self, seed: int = 0) -> None:
        self.client: int = pybullet.connect(pybullet.DIRECT)
        self._closed = False
        self.reset(seed)

    # ----------------------------------------------------------------- life cycle

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            pybullet.disconnect(physicsClientId=self.client)

    def _p(self, name: str, *args: Any, **kwargs: Any) -> Any:
        return getattr(pybullet, name)(*args, physicsClientId=self.client, **kwargs)

    def reset(self, seed: int) -> pb.ResetResponse:
        """Rebuild everything from the seed (about 0.1 s)."""
        if seed < 0 or seed >= 2**64:
            raise WorldError(ErrorKind.INVALID_ARGUMENT, f"seed must be in [0, 2^64), got {seed}")
        p = self._p
        p("resetSimulation")
        p("setAdditionalSearchPath", pybullet_data.getDataPath())
        p("setPhysicsEngineParameter", deterministicOverlappingPairs=1)
        p("setGravity", 0, 0, -9.81)
        p("setTimeStep", 1.0 / STEP_HZ)
        self.seed = seed
        self._placement_rng = random.Random(seed)
        self._perception_rng = random.Random(seed + 1_000_003)
        self.step_count = 0
        self.physics_seconds = 0.0
        self.busy_seconds = 0.0  # kept by the WorldActor
        self._reset_wall = time.perf_counter()
        self.plane = p("loadURDF", "plane.urdf")
        self.table = p("loadURDF", "table/table.urdf", [0.5, 0.0, 0.0], useFixedBase=True)
        self.tray = p(
            "loadURDF",
            "tray/traybox.urdf",
            [TRAY_XY[0], TRAY_XY[1], TABLE_TOP],
            useFixedBase=True,
            globalScaling=TRAY_SCALE,
        )
        self.arm = Arm(p)
        self.robot = self.arm.body
        self.objects: dict[str, int] = {}
        for spec in OBJECTS:
            dx = self._placement_rng.uniform(-0.02, 0.02)
            dy = self._placement_rng.uniform(-0.02, 0.02)
            yaw = self._placement_rng.uniform(-0.5, 0.5)
            body = p(
                "loadURDF",
                "cube_small.urdf",
                [spec.xy[0] + dx, spec.xy[1] + dy, TABLE_TOP + CUBE_SIZE / 2 + 0.001],
                p("getQuaternionFromEuler", [0, 0, yaw]),
                globalScaling=CUBE_SCALE,
            )
            p("changeVisualShape", body, -1, rgbaColor=list(spec.rgba))
            self.objects[spec.name] = body
        self.held: str | None = None
        self._grasp_constraint: int | None = None
        self.motion_enabled = True
        self.fault = ""
        self.io = IoBank(self._sense)
        run_to_end(self._settle(min_steps=24, max_steps=480))
        self.busy_seconds = self.physics_seconds  # the settling; the actor adds the rest
        return pb.ResetResponse(objects=self._object_list(), info=self.info())

    # ----------------------------------------------------------------- stepping

    def _step(self, steps: int) -> None:
        start = time.perf_counter()
        for _ in range(steps):
            pybullet.stepSimulation(physicsClientId=self.client)
        self.physics_seconds += time.perf_counter() - start
        self.step_count += steps

    def info(self) -> pb.WorldInfo:
        return pb.WorldInfo(
            seed=self.seed,
            step_count=self.step_count,
            sim_time=self.step_count / STEP_HZ,
            physics_seconds=self.physics_seconds,
            steps_per_second=(
                self.step_count / self.physics_seconds if self.physics_seconds > 0 else 0.0
            ),
            wall_seconds=time.perf_counter() - self._reset_wall,
            busy_seconds=self.busy_seconds,
        )

    def step(self, steps: int) -> Motion[pb.StepResponse]:
        if not 1 <= steps <= MAX_STEPS:
            raise WorldError(
                ErrorKind.INVALID_ARGUMENT, f"steps must be in [1, {MAX_STEPS}], got {steps}"
            )
        done = 0
        while done < steps:
            n = min(CHUNK_STEPS, steps - done)
            self._step(n)
            done += n
            if done < steps:
                yield
        return pb.StepResponse(info=self.info())

    def _settle(self, min_steps: int, max_steps: int) -> Motion[int]:
        """Step until every object is at rest (or the budget is spent); returns the steps."""
        done = 0
        while done < max_steps:
            self._step(CHUNK_STEPS)
            done += CHUNK_STEPS
            if done >= min_steps and self._objects_at_rest():
                break
            yield
        return done

    def _objects_at_rest(self) -> bool:
        for name, body in self.objects.items():
            if name == self.held:
                continue
            lin, ang = self._p("getBaseVelocity", body)
            if max(map(abs, lin)) > 1e-3 or max(map(abs, ang)) > 1e-2:
                return False
        return True

    # ----------------------------------------------------------------- objects

    def _body(self, name: str) -> int:
        try:
            return self.objects[name]
        except KeyError:
            known = ", ".join(sorted(self.objects))
            raise WorldError(
                ErrorKind.NOT_FOUND, f"unknown object {name!r}; the world has: {known}"
            ) from None

    def get_object(self, name: str) -> pb.WorldObject:
        body = self._body(name)
        pos, orn = self._p("getBasePositionAndOrientation", body)
        return pb.WorldObject(
            name=name,
            pose=to_pose(pos, orn),
            size_x=CUBE_SIZE,
            size_y=CUBE_SIZE,
            size_z=CUBE_SIZE,
            in_tray=in_tray(*pos),
            held=self.held == name,
        )

    def _object_list(self) -> list[pb.WorldObject]:
        return [self.get_object(name) for name in self.objects]

    def list_objects(self) -> pb.ListObjectsResponse:
        return pb.ListObjectsResponse(
            objects=self._object_list(),
            tray=pb.Tray(
                pose=to_pose((TRAY_XY[0], TRAY_XY[1], TABLE_TOP + 0.0075), (0, 0, 0, 1)),
                inner_size_x=TRAY_INNER,
                inner_size_y=TRAY_INNER,
                wall_height=TRAY_WALL,
            ),
        )

    def set_object_pose(self, name: str, pose: pb.Pose) -> Motion[pb.WorldObject]:
        body = self._body(name)
        if self.held == name:
            raise WorldError(
                ErrorKind.FAILED_PRECONDITION, f"object {name!r} is held by the gripper; release it"
            )
        finite((pose.x, pose.y, pose.z), "pose")
        q = quat(pose.orientation)
        finite(q, "pose.orientation")
        norm = math.sqrt(sum(c * c for c in q))
        orn = (0.0, 0.0, 0.0, 1.0) if norm == 0 else tuple(c / norm for c in q)
        if pose.z < TABLE_TOP:
            raise WorldError(
                ErrorKind.OUT_OF_RANGE,
                f"pose.z={pose.z:.3f} is below the table top ({TABLE_TOP})",
            )
        self._p("resetBasePositionAndOrientation", body, [pose.x, pose.y, pose.z], orn)
        self._p("resetBaseVelocity", body, [0, 0, 0], [0, 0, 0])
        yield from self._settle(min_steps=24, max_steps=960)
        return self.get_object(name)

    # ----------------------------------------------------------------- robot state

    def gripper_opening(self) -> float:
        return self.arm.gripper_opening()

    def robot_state(self) -> pb.RobotState:
        states = self._p("getJointStates", self.robot, ARM_JOINTS)
        pos, orn = self.arm.ee()
        return pb.RobotState(
            joints=[
                pb.JointState(
                    name=self.arm.joint_names[i],
                    position=s[0],
                    velocity=s[1],
                    lower_limit=self.arm.lower[i],
                    upper_limit=self.arm.upper[i],
                )
                for i, s in enumerate(states)
            ],
            end_effector=to_pose(pos, orn),
            gripper_opening=self.gripper_opening(),
            held_object=self.held or "",
            motion_enabled=self.motion_enabled,
            fault=self.fault,
        )

    def set_motion_enabled(self, enabled: bool, clear_faults: bool) -> pb.RobotState:
        self.motion_enabled = enabled
        if clear_faults:
            self.fault = ""
        return self.robot_state()

    def _require_motion(self, what: str) -> None:
        if not self.motion_enabled:
            raise WorldError(
                ErrorKind.FAILED_PRECONDITION,
                f"cannot {what}: robot motion is disabled (enable it with SetMotionEnabled)",
            )
        if not self._input(0):
            raise WorldError(
                ErrorKind.FAILED_PRECONDITION, f"cannot {what}: input 0 (safety_ok) is false"
            )

    def _check_safety(self, what: str) -> None:
        if not self._input(0):
            self.fault = f"{what} stopped: input 0 (safety_ok) went false"
            raise WorldError(ErrorKind.ABORTED, self.fault)

    # ----------------------------------------------------------------- moves

    def move(self, request: pb.MoveRobotRequest) -> Motion[pb.MoveRobotResponse]:
        """Validate a move request eagerly (errors before any step), then return its motion."""
        budget = step_budget(request.max_steps)
        speed = speed_factor(request.speed)
        if not math.isfinite(request.tolerance) or request.tolerance < 0:
            raise WorldError(
                ErrorKind.INVALID_ARGUMENT,
                f"tolerance must be a non-negative number, got {request.tolerance}",
            )
        kind = request.WhichOneof("target")
        if kind == "pose":
            pos = (request.pose.x, request.pose.y, request.pose.z)
            finite(pos, "pose")
            orn = target_orientation(request.pose, "pose")
            tolerance = request.tolerance or DEFAULT_TOLERANCE
            if pos[2] < TABLE_TOP + 0.005:
                raise WorldError(
                    ErrorKind.OUT_OF_RANGE,
                    f"pose.z={pos[2]:.3f} is below the table top ({TABLE_TOP} + 5 mm clearance)",
                )
            self._require_motion("move")
            q, err, orn_err = self.arm.solve_ik(pos, orn, good_enough=tolerance / 4)
            if err > REACH_TOLERANCE or orn_err > ORIENTATION_TOLERANCE:
                shoulder = (0.0, 0.0, TABLE_TOP + 0.333)
                raise WorldError(
                    ErrorKind.OUT_OF_RANGE,
                    f"pose ({pos[0]:.3f}, {pos[1]:.3f}, {pos[2]:.3f}) is out of reach: the closest"
                    f" the arm gets is {err * 100:.1f} cm and {math.degrees(orn_err):.1f} deg away"
                    f" (target {math.dist(pos, shoulder):.2f} m from the shoulder; reach about"
                    " 0.85 m)",
                )
            return self._move_cartesian(q, pos, orn, tolerance, budget, speed)
        if kind == "joints":
            targets = list(request.joints.positions)
            if len(targets) != len(ARM_JOINTS):
                raise WorldError(
                    ErrorKind.INVALID_ARGUMENT,
                    f"joints.positions must have {len(ARM_JOINTS)} values, got {len(targets)}",
                )
            finite(targets, "joints.positions")
            lower, upper = self.arm.lower, self.arm.upper
            for i, v in enumerate(targets):
                if not lower[i] <= v <= upper[i]:
                    raise WorldError(
                        ErrorKind.OUT_OF_RANGE,
                        f"joints.positions[{i}]={v:.3f} is outside {self.arm.joint_names[i]}'s"
                        f" limits [{lower[i]:.4f}, {upper[i]:.4f}]",
                    )
            self._require_motion("move")
            tolerance = request.tolerance or DEFAULT_JOINT_TOLERANCE
            return self._move_joints(targets, tolerance, budget, speed)
        raise WorldError(ErrorKind.INVALID_ARGUMENT, "move needs a target: set pose or joints")

    def _drive(
        self,
        targets: list[float],
        budget: int,
        speed: float,
        errors: Callable[[], tuple[float, float]],
        reached: Callable[[float, float], bool],
        describe: Callable[[float, float], str],
    ) -> Motion[pb.MoveRobotResponse]:
        self.arm.hold(targets, speed)
        steps = 0
        try:
            while True:
                self._step(CHUNK_STEPS)
                steps += CHUNK_STEPS
                e1, e2 = errors()
                if reached(e1, e2) and self.arm.speed() < SETTLED_SPEED:
                    return pb.MoveRobotResponse(
                        state=self.robot_state(),
                        steps=steps,
                        position_error=e1,
                        orientation_error=e2,
                    )
                if steps >= budget:
                    self.arm.hold(self.arm.positions())
                    self.fault = (
                        f"step budget exhausted: the move did not reach its target within"
                        f" {budget} steps ({budget / STEP_HZ:.1f} s simulated); {describe(e1, e2)}"
                    )
                    raise WorldError(ErrorKind.ABORTED, self.fault)
                self._check_safety("move")
                yield
        except GeneratorExit:
            # Cancelled between chunks: hold where the arm is now.
            self.arm.hold(self.arm.positions())
            raise
        except WorldError:
            self.arm.hold(self.arm.positions())
            raise

    def _move_cartesian(
        self,
        q: list[float],
        pos: Sequence[float],
        orn: Sequence[float],
        tolerance: float,
        budget: int,
        speed: float,
    ) -> Motion[pb.MoveRobotResponse]:
        def errors() -> tuple[float, float]:
            ee_pos, ee_orn = self.arm.ee()
            return math.dist(ee_pos, pos), angle_between(ee_orn, orn)

        return self._drive(
            q,
            budget,
            speed,
            errors,
            lambda e, o: e <= tolerance and o <= max(ORIENTATION_TOLERANCE, tolerance),
            lambda e, o: (
                f"the end effector is still {e * 100:.1f} cm and"
                f" {math.degrees(o):.1f} deg from the target"
            ),
        )

    def _move_joints(
        self, targets: list[float], tolerance: float, budget: int, speed: float
    ) -> Motion[pb.MoveRobotResponse]:
        def errors() -> tuple[float, float]:
            current = self.arm.positions()
            return 0.0, max(abs(a - b) for a, b in zip(current, targets, strict=True))

        return self._drive(
            targets,
            budget,
            speed,
            errors,
            lambda _e, j: j <= tolerance,
            lambda _e, j: f"the largest joint error is still {j:.3f} rad",
        )

    # ----------------------------------------------------------------- gripper

    def grasp(self, force: float) -> Motion[pb.GraspResponse]:
        if not math.isfinite(force) or force < 0:
            raise WorldError(ErrorKind.INVALID_ARGUMENT, f"force must be >= 0, got {force}")
        if self.held is not None:
            raise WorldError(
                ErrorKind.FAILED_PRECONDITION,
                f"already holding {self.held!r}; release it before grasping again",
            )
        self._require_motion("grasp")
        return self._grasp(force or 40.0)

    def _grasp(self, force: float) -> Motion[pb.GraspResponse]:
        self.arm.set_fingers(0.0, force)
        steps, last = 0, self.gripper_opening()
        while steps < STEP_HZ:
            self._step(CHUNK_STEPS)
            steps += CHUNK_STEPS
            opening = self.gripper_opening()
            if steps >= 24 and abs(opening - last) < 2e-4:
                break
            last = opening
            self._check_safety("grasp")
            yield
        name = between_fingers(self._p, self.robot, self.objects)
        if name is None:
            ee_pos, _ = self.arm.ee()
            nearest, distance = nearest_object(self._p, ee_pos, self.objects)
            raise WorldError(
                ErrorKind.FAILED_PRECONDITION,
                "grasp closed on nothing: no object between the fingers (gripper at"
                f" ({ee_pos[0]:.3f}, {ee_pos[1]:.3f}, {ee_pos[2]:.3f}), nearest object"
                f" {nearest!r} is {distance * 100:.1f} cm away)",
            )
        self._grasp_constraint = attach(self._p, self.robot, self.objects[name])
        self.held = name
        return pb.GraspResponse(object=self.get_object(name), state=self.robot_state())

    def release(self) -> Motion[pb.ReleaseResponse]:
        self._require_motion("release")
        return self._release()

    def _release(self) -> Motion[pb.ReleaseResponse]:
        name = self.held
        if self._grasp_constraint is not None:
            self._p("removeConstraint", self._grasp_constraint)
            self._grasp_constraint = None
        self.held = None
        self.arm.set_fingers(FINGER_OPEN, 40.0)
        steps = 0
        while steps < STEP_HZ and self.gripper_opening() < 2 * FINGER_OPEN - 0.002:
            self._step(CHUNK_STEPS)
            steps += CHUNK_STEPS
            yield
        yield from self._settle(min_steps=24, max_steps=960)
        return pb.ReleaseResponse(
            object=self.get_object(name) if name else None, state=self.robot_state()
        )

    # ----------------------------------------------------------------- digital I/O

    def _sense(self, index: int) -> bool:
        """An unforced input's value, from the cell's state."""
        if index == 0:
            return True
        if index == 1:
            return self.held is not None
        if index == 2:
            return True
        if index == 3:
            return all(o.in_tray for o in self._object_list())
        return False

    def _input(self, index: int) -> bool:
        return self.io.input_value(index)

    def read_io(self) -> pb.DigitalIo:
        return self.io.read_io()

    def write_outputs(self, values: Sequence[pb.OutputValue]) -> pb.DigitalIo:
        return self.io.write_outputs(values)

    def force_inputs(self, forces: Sequence[pb.InputForce]) -> pb.DigitalIo:
        return self.io.force_inputs(forces)

    # ----------------------------------------------------------------- cameras and perception

    def render(
        self, width: int, height: int, camera: pb.Camera.ValueType
    ) -> pb.RenderSnapshotResponse:
        return render(self._p, width, height, camera, self.arm.ee)

    def estimate_pose(self, name: str, camera: pb.Camera.ValueType) -> pb.EstimatePoseResponse:
        """True pose + seeded noise; the score falls off-axis, with distance and occlusion."""
        body = self._body(name)
        _, model = camera_model(camera, pb.CAMERA_WRIST, self.arm.ee)
        return estimate_pose(self._p, name, body, model, self._perception_rng)

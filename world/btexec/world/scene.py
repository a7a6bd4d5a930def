"""The PyBullet robot cell: a table, a Franka Panda, three cubes and a tray.

A Scene is not thread-safe: exactly one thread (the WorldActor's) calls it. Quick calls return
their answer; calls that advance simulated time (moves, grasp, release, step, settle) are
*motions*: generators that yield after every chunk of steps and return their answer at the end,
so the actor can serve other calls, pace, or cancel (`close()`) between chunks. Nothing moves
between calls, so the same seed and the same calls give the same poses, bit for bit.
"""

from __future__ import annotations

import math
import random
import time
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
import pybullet
import pybullet_data
from btexec.v1 import world_pb2 as pb
from btexec.world.errors import ErrorKind, WorldError
from btexec.world.png import encode_png

T = TypeVar("T")
Motion = Generator[None, None, T]

STEP_HZ = 240
CHUNK_STEPS = 8
TABLE_TOP = 0.625
ARM_JOINTS = tuple(range(7))
FINGER_JOINTS = (9, 10)
EE_LINK = 11
FINGER_OPEN = 0.04
HOME = (0.0, -0.4, 0.0, -2.2, 0.0, 1.8, 0.785)
# The gripper pointing straight down, yaw 0.
DOWN = (1.0, 0.0, 0.0, 0.0)
MAX_STEPS = 240_000
DEFAULT_MAX_STEPS = 2400
DEFAULT_TOLERANCE = 0.005
DEFAULT_JOINT_TOLERANCE = 0.01
ORIENTATION_TOLERANCE = 0.05
SETTLED_SPEED = 0.05
REACH_TOLERANCE = 0.005
MAX_IMAGE = (1280, 960)
CUBE_SCALE = 0.8
CUBE_SIZE = 0.05 * CUBE_SCALE
TRAY_XY = (0.45, 0.38)
TRAY_SCALE = 0.5
TRAY_INNER = 0.23
TRAY_WALL = 0.064
INPUT_NAMES = (
    "safety_ok",
    "part_in_gripper",
    "tray_present",
    "all_parts_in_tray",
    "spare_4",
    "spare_5",
    "spare_6",
    "spare_7",
)
OUTPUT_COUNT = 8


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    xy: tuple[float, float]
    rgba: tuple[float, float, float, float]


OBJECTS = (
    ObjectSpec("red_cube", (0.55, -0.22), (0.85, 0.12, 0.10, 1.0)),
    ObjectSpec("green_cube", (0.40, -0.12), (0.15, 0.70, 0.20, 1.0)),
    ObjectSpec("blue_cube", (0.62, 0.02), (0.15, 0.30, 0.90, 1.0)),
)


@dataclass(frozen=True)
class CameraModel:
    """A camera for rendering and for perception's score."""

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float]
    fov: float  # vertical, degrees
    half_view: float  # radians: perception's view factor reaches 0 here
    near_range: float  # metres: full distance factor up to here
    far_range: float  # metres: distance factor 0 from here


FIXED_CAMERAS = {
    pb.CAMERA_SCENE: CameraModel(
        (1.30, -0.90, 1.45), (0.35, 0.05, 0.80), (0, 0, 1), 50, math.radians(30), 1.6, 2.5
    ),
    pb.CAMERA_TOP: CameraModel(
        (0.42, 0.05, 2.05), (0.42, 0.05, 0.625), (1, 0, 0), 45, math.radians(30), 1.6, 2.5
    ),
}
WRIST_HALF_VIEW = math.radians(35)
WRIST_RANGE = (0.6, 1.5)


def _finite(values: Sequence[float], where: str) -> None:
    for v in values:
        if not math.isfinite(v):
            raise WorldError(ErrorKind.INVALID_ARGUMENT, f"{where} is not finite: {list(values)}")


def _angle_between(q1: Sequence[float], q2: Sequence[float]) -> float:
    dot = abs(sum(a * b for a, b in zip(q1, q2, strict=True)))
    return 2.0 * math.acos(min(1.0, dot))


def _rotate(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    m = pybullet.getMatrixFromQuaternion(q)
    return (
        m[0] * v[0] + m[1] * v[1] + m[2] * v[2],
        m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
        m[6] * v[0] + m[7] * v[1] + m[8] * v[2],
    )


def _quat(q: pb.Quaternion) -> tuple[float, float, float, float]:
    return (q.x, q.y, q.z, q.w)


def _pose(pos: Sequence[float], orn: Sequence[float]) -> pb.Pose:
    return pb.Pose(
        x=pos[0],
        y=pos[1],
        z=pos[2],
        orientation=pb.Quaternion(x=orn[0], y=orn[1], z=orn[2], w=orn[3]),
    )


def target_orientation(pose: pb.Pose, where: str) -> tuple[float, float, float, float]:
    """The pose's orientation as a unit quaternion; all zero means gripper down, yaw 0."""
    q = _quat(pose.orientation)
    _finite(q, f"{where}.orientation")
    norm = math.sqrt(sum(c * c for c in q))
    if norm == 0.0:
        return DOWN
    if abs(norm - 1.0) > 0.01:
        raise WorldError(
            ErrorKind.INVALID_ARGUMENT,
            f"{where}.orientation is not a unit quaternion (norm {norm:.3f});"
            " leave it unset for the gripper pointing down",
        )
    return (q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm)


def run_to_end(motion: Motion[T]) -> T:
    """Drive a motion to its end on the calling thread (for tests and scripts)."""
    while True:
        try:
            next(motion)
        except StopIteration as stop:
            return stop.value  # type: ignore[no-any-return]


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
        self.robot = p("loadURDF", "franka_panda/panda.urdf", [0, 0, TABLE_TOP], useFixedBase=True)
        infos = [p("getJointInfo", self.robot, j) for j in range(p("getNumJoints", self.robot))]
        self._joint_names = [infos[j][1].decode() for j in ARM_JOINTS]
        self._lower = [infos[j][8] for j in ARM_JOINTS]
        self._upper = [infos[j][9] for j in ARM_JOINTS]
        self._max_force = [infos[j][10] for j in ARM_JOINTS]
        self._max_velocity = [infos[j][11] for j in ARM_JOINTS]
        for j, q in zip(ARM_JOINTS, HOME, strict=True):
            p("resetJointState", self.robot, j, q)
        for j in FINGER_JOINTS:
            p("resetJointState", self.robot, j, FINGER_OPEN)
            p("changeDynamics", self.robot, j, lateralFriction=1.0)
        self._hold_arm(list(HOME))
        self._set_fingers(FINGER_OPEN, 40.0)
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
        self.forced_inputs: dict[int, bool] = {}
        self.outputs = [False] * OUTPUT_COUNT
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

    def _in_tray(self, x: float, y: float, z: float) -> bool:
        half = TRAY_INNER / 2
        return (
            abs(x - TRAY_XY[0]) <= half
            and abs(y - TRAY_XY[1]) <= half
            and TABLE_TOP < z < TABLE_TOP + TRAY_WALL
        )

    def get_object(self, name: str) -> pb.WorldObject:
        body = self._body(name)
        pos, orn = self._p("getBasePositionAndOrientation", body)
        return pb.WorldObject(
            name=name,
            pose=_pose(pos, orn),
            size_x=CUBE_SIZE,
            size_y=CUBE_SIZE,
            size_z=CUBE_SIZE,
            in_tray=self._in_tray(*pos),
            held=self.held == name,
        )

    def _object_list(self) -> list[pb.WorldObject]:
        return [self.get_object(name) for name in self.objects]

    def list_objects(self) -> pb.ListObjectsResponse:
        return pb.ListObjectsResponse(
            objects=self._object_list(),
            tray=pb.Tray(
                pose=_pose((TRAY_XY[0], TRAY_XY[1], TABLE_TOP + 0.0075), (0, 0, 0, 1)),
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
        _finite((pose.x, pose.y, pose.z), "pose")
        q = _quat(pose.orientation)
        _finite(q, "pose.orientation")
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

    def _arm_positions(self) -> list[float]:
        return [s[0] for s in self._p("getJointStates", self.robot, ARM_JOINTS)]

    def _ee(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        state = self._p("getLinkState", self.robot, EE_LINK, computeForwardKinematics=True)
        return tuple(state[4]), tuple(state[5])

    def gripper_opening(self) -> float:
        return float(sum(s[0] for s in self._p("getJointStates", self.robot, FINGER_JOINTS)))

    def robot_state(self) -> pb.RobotState:
        states = self._p("getJointStates", self.robot, ARM_JOINTS)
        pos, orn = self._ee()
        return pb.RobotState(
            joints=[
                pb.JointState(
                    name=self._joint_names[i],
                    position=s[0],
                    velocity=s[1],
                    lower_limit=self._lower[i],
                    upper_limit=self._upper[i],
                )
                for i, s in enumerate(states)
            ],
            end_effector=_pose(pos, orn),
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

    # ----------------------------------------------------------------- motors

    def _hold_arm(self, targets: Sequence[float], speed: float = 1.0) -> None:
        for i, j in enumerate(ARM_JOINTS):
            self._p(
                "setJointMotorControl2",
                self.robot,
                j,
                pybullet.POSITION_CONTROL,
                targetPosition=targets[i],
                force=self._max_force[i],
                maxVelocity=self._max_velocity[i] * speed,
            )

    def _set_fingers(self, each: float, force: float) -> None:
        for j in FINGER_JOINTS:
            self._p(
                "setJointMotorControl2",
                self.robot,
                j,
                pybullet.POSITION_CONTROL,
                targetPosition=each,
                force=force,
                maxVelocity=0.2,
            )

    # ----------------------------------------------------------------- moves

    def _solve_ik(
        self, pos: Sequence[float], orn: Sequence[float], good_enough: float = 1e-4
    ) -> tuple[list[float], float, float]:
        """IK with joint limits and rest poses, refined from its own answer until its forward
        kinematics is within good_enough (metres); returns the joint solution and the position
        and orientation error of its forward kinematics."""
        p = self._p
        saved = p("getJointStates", self.robot, ARM_JOINTS)
        lower = [*self._lower, 0.0, 0.0]
        upper = [*self._upper, FINGER_OPEN, FINGER_OPEN]
        ranges = [u - lo for lo, u in zip(lower, upper, strict=True)]
        fingers = [s[0] for s in p("getJointStates", self.robot, FINGER_JOINTS)]
        rest = [*HOME, *fingers]
        best: tuple[list[float], float, float] | None = None
        try:
            for _ in range(6):
                q = p(
                    "calculateInverseKinematics",
                    self.robot,
                    EE_LINK,
                    list(pos),
                    list(orn),
                    lowerLimits=lower,
                    upperLimits=upper,
                    jointRanges=ranges,
                    restPoses=rest,
                    maxNumIterations=200,
                    residualThreshold=1e-6,
                )
                arm = [
                    min(max(v, lo), hi)
                    for v, lo, hi in zip(q[:7], self._lower, self._upper, strict=True)
                ]
                for j, v in zip(ARM_JOINTS, arm, strict=True):
                    p("resetJointState", self.robot, j, v)
                fk_pos, fk_orn = self._ee()
                err = math.dist(fk_pos, pos)
                orn_err = _angle_between(fk_orn, orn)
                if best is None or err + 0.1 * orn_err < best[1] + 0.1 * best[2]:
                    best = (arm, err, orn_err)
                if err < good_enough and orn_err < 0.01:
                    break
        finally:
            for j, s in zip(ARM_JOINTS, saved, strict=True):
                p("resetJointState", self.robot, j, s[0], s[1])
        assert best is not None
        return best

    def _budget(self, max_steps: int) -> int:
        if max_steps == 0:
            return DEFAULT_MAX_STEPS
        if max_steps > MAX_STEPS:
            raise WorldError(
                ErrorKind.INVALID_ARGUMENT,
                f"max_steps must be at most {MAX_STEPS}, got {max_steps}",
            )
        return max_steps

    @staticmethod
    def _speed(speed: float) -> float:
        if speed == 0:
            return 1.0
        if not (0 < speed <= 1):
            raise WorldError(ErrorKind.INVALID_ARGUMENT, f"speed must be in (0, 1], got {speed}")
        return speed

    def move(self, request: pb.MoveRobotRequest) -> Motion[pb.MoveRobotResponse]:
        """Validate a move request eagerly (errors before any step), then return its motion."""
        budget = self._budget(request.max_steps)
        speed = self._speed(request.speed)
        if not math.isfinite(request.tolerance) or request.tolerance < 0:
            raise WorldError(
                ErrorKind.INVALID_ARGUMENT,
                f"tolerance must be a non-negative number, got {request.tolerance}",
            )
        kind = request.WhichOneof("target")
        if kind == "pose":
            pos = (request.pose.x, request.pose.y, request.pose.z)
            _finite(pos, "pose")
            orn = target_orientation(request.pose, "pose")
            tolerance = request.tolerance or DEFAULT_TOLERANCE
            if pos[2] < TABLE_TOP + 0.005:
                raise WorldError(
                    ErrorKind.OUT_OF_RANGE,
                    f"pose.z={pos[2]:.3f} is below the table top ({TABLE_TOP} + 5 mm clearance)",
                )
            self._require_motion("move")
            q, err, orn_err = self._solve_ik(pos, orn, good_enough=tolerance / 4)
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
            _finite(targets, "joints.positions")
            for i, v in enumerate(targets):
                if not self._lower[i] <= v <= self._upper[i]:
                    raise WorldError(
                        ErrorKind.OUT_OF_RANGE,
                        f"joints.positions[{i}]={v:.3f} is outside {self._joint_names[i]}'s limits"
                        f" [{self._lower[i]:.4f}, {self._upper[i]:.4f}]",
                    )
            self._require_motion("move")
            tolerance = request.tolerance or DEFAULT_JOINT_TOLERANCE
            return self._move_joints(targets, tolerance, budget, speed)
        raise WorldError(ErrorKind.INVALID_ARGUMENT, "move needs a target: set pose or joints")

    def _arm_speed(self) -> float:
        return float(max(abs(s[1]) for s in self._p("getJointStates", self.robot, ARM_JOINTS)))

    def _drive(
        self,
        targets: list[float],
        budget: int,
        speed: float,
        errors: Callable[[], tuple[float, float]],
        reached: Callable[[float, float], bool],
        describe: Callable[[float, float], str],
    ) -> Motion[pb.MoveRobotResponse]:
        self._hold_arm(targets, speed)
        steps = 0
        try:
            while True:
                self._step(CHUNK_STEPS)
                steps += CHUNK_STEPS
                e1, e2 = errors()
                if reached(e1, e2) and self._arm_speed() < SETTLED_SPEED:
                    return pb.MoveRobotResponse(
                        state=self.robot_state(),
                        steps=steps,
                        position_error=e1,
                        orientation_error=e2,
                    )
                if steps >= budget:
                    self._hold_arm(self._arm_positions())
                    self.fault = (
                        f"step budget exhausted: the move did not reach its target within"
                        f" {budget} steps ({budget / STEP_HZ:.1f} s simulated); {describe(e1, e2)}"
                    )
                    raise WorldError(ErrorKind.ABORTED, self.fault)
                self._check_safety("move")
                yield
        except GeneratorExit:
            # Cancelled between chunks: hold where the arm is now.
            self._hold_arm(self._arm_positions())
            raise
        except WorldError:
            self._hold_arm(self._arm_positions())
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
            ee_pos, ee_orn = self._ee()
            return math.dist(ee_pos, pos), _angle_between(ee_orn, orn)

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
            current = self._arm_positions()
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

    def _between_fingers(self) -> str | None:
        """The object touching both fingers, if any."""
        for name, body in self.objects.items():
            left = self._p("getContactPoints", self.robot, body, FINGER_JOINTS[0], -1)
            right = self._p("getContactPoints", self.robot, body, FINGER_JOINTS[1], -1)
            if left and right:
                return name
        return None

    def _nearest_object(self) -> tuple[str, float]:
        ee_pos, _ = self._ee()
        best = ("", math.inf)
        for name, body in self.objects.items():
            pos, _ = self._p("getBasePositionAndOrientation", body)
            d = math.dist(pos, ee_pos)
            if d < best[1]:
                best = (name, d)
        return best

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
        self._set_fingers(0.0, force)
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
        name = self._between_fingers()
        if name is None:
            nearest, distance = self._nearest_object()
            ee_pos, _ = self._ee()
            raise WorldError(
                ErrorKind.FAILED_PRECONDITION,
                "grasp closed on nothing: no object between the fingers (gripper at"
                f" ({ee_pos[0]:.3f}, {ee_pos[1]:.3f}, {ee_pos[2]:.3f}), nearest object"
                f" {nearest!r} is {distance * 100:.1f} cm away)",
            )
        body = self.objects[name]
        link = self._p("getLinkState", self.robot, EE_LINK, computeForwardKinematics=True)
        inv_pos, inv_orn = self._p("invertTransform", link[0], link[1])
        obj_pos, obj_orn = self._p("getBasePositionAndOrientation", body)
        rel_pos, rel_orn = self._p("multiplyTransforms", inv_pos, inv_orn, obj_pos, obj_orn)
        constraint = self._p(
            "createConstraint",
            self.robot,
            EE_LINK,
            body,
            -1,
            pybullet.JOINT_FIXED,
            [0, 0, 0],
            rel_pos,
            [0, 0, 0],
            rel_orn,
            [0, 0, 0, 1],
        )
        self._p("changeConstraint", constraint, maxForce=500)
        self._grasp_constraint = constraint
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
        self._set_fingers(FINGER_OPEN, 40.0)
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

    def _input(self, index: int) -> bool:
        if index in self.forced_inputs:
            return self.forced_inputs[index]
        if index == 0:
            return True
        if index == 1:
            return self.held is not None
        if index == 2:
            return True
        if index == 3:
            return all(o.in_tray for o in self._object_list())
        return False

    def read_io(self) -> pb.DigitalIo:
        return pb.DigitalIo(
            inputs=[
                pb.DigitalInput(
                    index=i, name=name, value=self._input(i), forced=i in self.forced_inputs
                )
                for i, name in enumerate(INPUT_NAMES)
            ],
            outputs=self.outputs,
        )

    def write_outputs(self, values: Sequence[pb.OutputValue]) -> pb.DigitalIo:
        for n, v in enumerate(values):
            if v.index >= OUTPUT_COUNT:
                raise WorldError(
                    ErrorKind.INVALID_ARGUMENT,
                    f"outputs[{n}].index={v.index}: the bank has outputs 0..{OUTPUT_COUNT - 1}",
                )
        for v in values:
            self.outputs[v.index] = v.value
        return self.read_io()

    def force_inputs(self, forces: Sequence[pb.InputForce]) -> pb.DigitalIo:
        for n, f in enumerate(forces):
            if f.index >= len(INPUT_NAMES):
                raise WorldError(
                    ErrorKind.INVALID_ARGUMENT,
                    f"inputs[{n}].index={f.index}: the bank has inputs 0..{len(INPUT_NAMES) - 1}",
                )
        for f in forces:
            if f.release:
                self.forced_inputs.pop(f.index, None)
            else:
                self.forced_inputs[f.index] = f.value
        return self.read_io()

    # ----------------------------------------------------------------- cameras

    def _camera(
        self, camera: pb.Camera.ValueType, default: pb.Camera.ValueType
    ) -> tuple[pb.Camera.ValueType, CameraModel]:
        camera = camera or default
        if camera in FIXED_CAMERAS:
            return camera, FIXED_CAMERAS[camera]
        if camera == pb.CAMERA_WRIST:
            pos, orn = self._ee()
            axis = _rotate(orn, (0, 0, 1))
            up = _rotate(orn, (1, 0, 0))
            eye = tuple(p + 0.01 * a for p, a in zip(pos, axis, strict=True))
            target = tuple(e + 0.5 * a for e, a in zip(eye, axis, strict=True))
            return camera, CameraModel(
                eye,  # type: ignore[arg-type]
                target,  # type: ignore[arg-type]
                up,
                60,
                WRIST_HALF_VIEW,
                *WRIST_RANGE,
            )
        raise WorldError(ErrorKind.INVALID_ARGUMENT, f"camera: unknown value {camera}")

    def render(
        self, width: int, height: int, camera: pb.Camera.ValueType
    ) -> pb.RenderSnapshotResponse:
        width, height = width or 320, height or 240
        if not (16 <= width <= MAX_IMAGE[0] and 16 <= height <= MAX_IMAGE[1]):
            raise WorldError(
                ErrorKind.INVALID_ARGUMENT,
                f"image size {width}x{height} is outside 16x16..{MAX_IMAGE[0]}x{MAX_IMAGE[1]}",
            )
        camera, model = self._camera(camera, pb.CAMERA_SCENE)
        view = self._p("computeViewMatrix", model.eye, model.target, model.up)
        proj = self._p("computeProjectionMatrixFOV", model.fov, width / height, 0.02, 6.0)
        _, _, rgba, _, _ = self._p(
            "getCameraImage",
            width,
            height,
            view,
            proj,
            renderer=pybullet.ER_TINY_RENDERER,
            flags=pybullet.ER_NO_SEGMENTATION_MASK,
            lightDirection=[0.6, -0.4, 1.0],
        )
        pixels = np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)
        return pb.RenderSnapshotResponse(
            png=encode_png(pixels), width=width, height=height, camera=camera
        )

    # ----------------------------------------------------------------- perception

    def estimate_pose(self, name: str, camera: pb.Camera.ValueType) -> pb.EstimatePoseResponse:
        """True pose + seeded noise; the score falls off-axis, with distance and occlusion."""
        body = self._body(name)
        camera, model = self._camera(camera, pb.CAMERA_WRIST)
        pos, orn = self._p("getBasePositionAndOrientation", body)
        eye = np.array(model.eye)
        axis = np.array(model.target) - eye
        axis /= np.linalg.norm(axis)
        to_obj = np.array(pos) - eye
        distance = float(np.linalg.norm(to_obj))
        off_axis = math.acos(max(-1.0, min(1.0, float(np.dot(axis, to_obj)) / distance)))
        view = max(0.0, 1.0 - (off_axis / model.half_view) ** 2)
        span = model.far_range - model.near_range
        dist_factor = min(1.0, max(0.0, (model.far_range - distance) / span))
        # Sight lines to the centre and four points near the top face's corners.
        half = 0.4 * CUBE_SIZE
        corners = [(sx * half, sy * half, half) for sx in (-1, 1) for sy in (-1, 1)]
        points = [(0.0, 0.0, 0.0), *corners]
        targets = [self._p("multiplyTransforms", pos, orn, pt, (0, 0, 0, 1))[0] for pt in points]
        hits = self._p("rayTestBatch", [model.eye] * len(targets), targets)
        visible = sum(1 for h in hits if h[0] == body) / len(targets)
        score = view * dist_factor * visible
        rng = self._perception_rng
        sigma = 0.001 + 0.02 * (1.0 - score)
        noisy = (
            pos[0] + rng.gauss(0, sigma),
            pos[1] + rng.gauss(0, sigma),
            pos[2] + rng.gauss(0, sigma / 2),
        )
        yaw_noise = rng.gauss(0, 0.01 + 0.2 * (1.0 - score))
        noisy_orn = self._p(
            "multiplyTransforms",
            (0, 0, 0),
            self._p("getQuaternionFromEuler", (0, 0, yaw_noise)),
            (0, 0, 0),
            orn,
        )[1]
        return pb.EstimatePoseResponse(
            object=name,
            pose=_pose(noisy, noisy_orn),
            score=score,
            view_factor=view,
            distance_factor=dist_factor,
            visible_fraction=visible,
            in_tray=self._in_tray(*noisy),
        )

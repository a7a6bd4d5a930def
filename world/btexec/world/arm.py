"""The Franka Panda: its joints and limits, its motors, forward and inverse kinematics.

An Arm only reads and commands the robot; stepping, faults and safety stay with the Scene.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import pybullet
from btexec.world.geometry import Call, angle_between
from btexec.world.layout import ARM_JOINTS, EE_LINK, FINGER_JOINTS, FINGER_OPEN, HOME, TABLE_TOP


class Arm:
    """Loads the Panda on the table at HOME with the fingers open, and holds it there."""

    def __init__(self, p: Call) -> None:
        self._p = p
        self.body: int = p(
            "loadURDF", "franka_panda/panda.urdf", [0, 0, TABLE_TOP], useFixedBase=True
        )
        infos = [p("getJointInfo", self.body, j) for j in range(p("getNumJoints", self.body))]
        self.joint_names: list[str] = [infos[j][1].decode() for j in ARM_JOINTS]
        self.lower: list[float] = [infos[j][8] for j in ARM_JOINTS]
        self.upper: list[float] = [infos[j][9] for j in ARM_JOINTS]
        self._max_force: list[float] = [infos[j][10] for j in ARM_JOINTS]
        self._max_velocity: list[float] = [infos[j][11] for j in ARM_JOINTS]
        for j, q in zip(ARM_JOINTS, HOME, strict=True):
            p("resetJointState", self.body, j, q)
        for j in FINGER_JOINTS:
            p("resetJointState", self.body, j, FINGER_OPEN)
            p("changeDynamics", self.body, j, lateralFriction=1.0)
        self.hold(list(HOME))
        self.set_fingers(FINGER_OPEN, 40.0)

    # ----------------------------------------------------------------- state

    def positions(self) -> list[float]:
        return [s[0] for s in self._p("getJointStates", self.body, ARM_JOINTS)]

    def ee(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        state = self._p("getLinkState", self.body, EE_LINK, computeForwardKinematics=True)
        return tuple(state[4]), tuple(state[5])

    def gripper_opening(self) -> float:
        return float(sum(s[0] for s in self._p("getJointStates", self.body, FINGER_JOINTS)))

    def speed(self) -> float:
        return float(max(abs(s[1]) for s in self._p("getJointStates", self.body, ARM_JOINTS)))

    # ----------------------------------------------------------------- motors

    def hold(self, targets: Sequence[float], speed: float = 1.0) -> None:
        for i, j in enumerate(ARM_JOINTS):
            self._p(
                "setJointMotorControl2",
                self.body,
                j,
                pybullet.POSITION_CONTROL,
                targetPosition=targets[i],
                force=self._max_force[i],
                maxVelocity=self._max_velocity[i] * speed,
            )

    def set_fingers(self, each: float, force: float) -> None:
        for j in FINGER_JOINTS:
            self._p(
                "setJointMotorControl2",
                self.body,
                j,
                pybullet.POSITION_CONTROL,
                targetPosition=each,
                force=force,
                maxVelocity=0.2,
            )

    # ----------------------------------------------------------------- inverse kinematics

    def solve_ik(
        self, pos: Sequence[float], orn: Sequence[float], good_enough: float = 1e-4
    ) -> tuple[list[float], float, float]:
        """IK with joint limits and rest poses, refined from its own answer until its forward
        kinematics is within good_enough (metres); returns the joint solution and the position
        and orientation error of its forward kinematics."""
        p = self._p
        saved = p("getJointStates", self.body, ARM_JOINTS)
        lower = [*self.lower, 0.0, 0.0]
        upper = [*self.upper, FINGER_OPEN, FINGER_OPEN]
        ranges = [u - lo for lo, u in zip(lower, upper, strict=True)]
        fingers = [s[0] for s in p("getJointStates", self.body, FINGER_JOINTS)]
        rest = [*HOME, *fingers]
        best: tuple[list[float], float, float] | None = None
        try:
            for _ in range(6):
                q = p(
                    "calculateInverseKinematics",
                    self.body,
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
                    for v, lo, hi in zip(q[:7], self.lower, self.upper, strict=True)
                ]
                for j, v in zip(ARM_JOINTS, arm, strict=True):
                    p("resetJointState", self.body, j, v)
                fk_pos, fk_orn = self.ee()
                err = math.dist(fk_pos, pos)
                orn_err = angle_between(fk_orn, orn)
                if best is None or err + 0.1 * orn_err < best[1] + 0.1 * best[2]:
                    best = (arm, err, orn_err)
                if err < good_enough and orn_err < 0.01:
                    break
        finally:
            for j, s in zip(ARM_JOINTS, saved, strict=True):
                p("resetJointState", self.body, j, s[0], s[1])
        assert best is not None
        return best

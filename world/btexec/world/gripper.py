"""What the gripper closed on, and fixing a grasped object to the hand."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import pybullet
from btexec.world.geometry import Call
from btexec.world.layout import EE_LINK, FINGER_JOINTS


def between_fingers(p: Call, robot: int, objects: Mapping[str, int]) -> str | None:
    """The object touching both fingers, if any."""
    for name, body in objects.items():
        left = p("getContactPoints", robot, body, FINGER_JOINTS[0], -1)
        right = p("getContactPoints", robot, body, FINGER_JOINTS[1], -1)
        if left and right:
            return name
    return None


def nearest_object(
    p: Call, ee_pos: Sequence[float], objects: Mapping[str, int]
) -> tuple[str, float]:
    """The object whose base is closest to the end effector, for 'closed on nothing' errors."""
    best = ("", math.inf)
    for name, body in objects.items():
        pos, _ = p("getBasePositionAndOrientation", body)
        d = math.dist(pos, ee_pos)
        if d < best[1]:
            best = (name, d)
    return best


def attach(p: Call, robot: int, body: int) -> int:
    """Fix the body to the hand where it is now; returns the constraint to remove on release."""
    link = p("getLinkState", robot, EE_LINK, computeForwardKinematics=True)
    inv_pos, inv_orn = p("invertTransform", link[0], link[1])
    obj_pos, obj_orn = p("getBasePositionAndOrientation", body)
    rel_pos, rel_orn = p("multiplyTransforms", inv_pos, inv_orn, obj_pos, obj_orn)
    constraint: int = p(
        "createConstraint",
        robot,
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
    p("changeConstraint", constraint, maxForce=500)
    return constraint

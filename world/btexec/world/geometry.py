"""Pose maths shared by the scene modules, and the shape of a bound PyBullet call."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import pybullet
from btexec.v1 import world_pb2 as pb
from btexec.world.errors import ErrorKind, WorldError
from btexec.world.layout import DOWN

# A PyBullet function called by name on the scene's client: `p("getBaseVelocity", body)`.
Call = Callable[..., Any]


def finite(values: Sequence[float], where: str) -> None:
    for v in values:
        if not math.isfinite(v):
            raise WorldError(ErrorKind.INVALID_ARGUMENT, f"{where} is not finite: {list(values)}")


def angle_between(q1: Sequence[float], q2: Sequence[float]) -> float:
    dot = abs(sum(a * b for a, b in zip(q1, q2, strict=True)))
    return 2.0 * math.acos(min(1.0, dot))


def rotate(q: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
    m = pybullet.getMatrixFromQuaternion(q)
    return (
        m[0] * v[0] + m[1] * v[1] + m[2] * v[2],
        m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
        m[6] * v[0] + m[7] * v[1] + m[8] * v[2],
    )


def quat(q: pb.Quaternion) -> tuple[float, float, float, float]:
    return (q.x, q.y, q.z, q.w)


def to_pose(pos: Sequence[float], orn: Sequence[float]) -> pb.Pose:
    return pb.Pose(
        x=pos[0],
        y=pos[1],
        z=pos[2],
        orientation=pb.Quaternion(x=orn[0], y=orn[1], z=orn[2], w=orn[3]),
    )


def target_orientation(pose: pb.Pose, where: str) -> tuple[float, float, float, float]:
    """The pose's orientation as a unit quaternion; all zero means gripper down, yaw 0."""
    q = quat(pose.orientation)
    finite(q, f"{where}.orientation")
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

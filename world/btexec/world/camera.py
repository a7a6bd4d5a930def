"""The cameras (two fixed, one on the wrist) and rendering a snapshot from one of them."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import pybullet
from btexec.v1 import world_pb2 as pb
from btexec.world.errors import ErrorKind, WorldError
from btexec.world.geometry import Call, rotate
from btexec.world.png import encode_png

MAX_IMAGE = (1280, 960)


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

# The end effector's position and orientation, asked only for the wrist camera.
EndEffector = Callable[[], tuple[Sequence[float], Sequence[float]]]


def camera_model(
    camera: pb.Camera.ValueType, default: pb.Camera.ValueType, ee: EndEffector
) -> tuple[pb.Camera.ValueType, CameraModel]:
    """The camera asked for (or the default when unspecified) and where it looks from."""
    camera = camera or default
    if camera in FIXED_CAMERAS:
        return camera, FIXED_CAMERAS[camera]
    if camera == pb.CAMERA_WRIST:
        pos, orn = ee()
        axis = rotate(orn, (0, 0, 1))
        up = rotate(orn, (1, 0, 0))
        eye = (pos[0] + 0.01 * axis[0], pos[1] + 0.01 * axis[1], pos[2] + 0.01 * axis[2])
        target = (eye[0] + 0.5 * axis[0], eye[1] + 0.5 * axis[1], eye[2] + 0.5 * axis[2])
        return camera, CameraModel(
            eye,
            target,
            up,
            60,
            WRIST_HALF_VIEW,
            *WRIST_RANGE,
        )
    raise WorldError(ErrorKind.INVALID_ARGUMENT, f"camera: unknown value {camera}")


def render(
    p: Call, width: int, height: int, camera: pb.Camera.ValueType, ee: EndEffector
) -> pb.RenderSnapshotResponse:
    """A PNG snapshot from the camera (the scene camera when unspecified), 320x240 by default."""
    width, height = width or 320, height or 240
    if not (16 <= width <= MAX_IMAGE[0] and 16 <= height <= MAX_IMAGE[1]):
        raise WorldError(
            ErrorKind.INVALID_ARGUMENT,
            f"image size {width}x{height} is outside 16x16..{MAX_IMAGE[0]}x{MAX_IMAGE[1]}",
        )
    camera, model = camera_model(camera, pb.CAMERA_SCENE, ee)
    view = p("computeViewMatrix", model.eye, model.target, model.up)
    proj = p("computeProjectionMatrixFOV", model.fov, width / height, 0.02, 6.0)
    _, _, rgba, _, _ = p(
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

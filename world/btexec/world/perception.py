"""Simulated pose estimation: the true pose plus seeded noise that grows as the score falls."""

from __future__ import annotations

import math
import random

import numpy as np
from btexec.v1 import world_pb2 as pb
from btexec.world.camera import CameraModel
from btexec.world.geometry import Call, to_pose
from btexec.world.layout import CUBE_SIZE, in_tray


def estimate_pose(
    p: Call, name: str, body: int, model: CameraModel, rng: random.Random
) -> pb.EstimatePoseResponse:
    """True pose + seeded noise; the score falls off-axis, with distance and occlusion."""
    pos, orn = p("getBasePositionAndOrientation", body)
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
    targets = [p("multiplyTransforms", pos, orn, pt, (0, 0, 0, 1))[0] for pt in points]
    hits = p("rayTestBatch", [model.eye] * len(targets), targets)
    visible = sum(1 for h in hits if h[0] == body) / len(targets)
    score = view * dist_factor * visible
    sigma = 0.001 + 0.02 * (1.0 - score)
    noisy = (
        pos[0] + rng.gauss(0, sigma),
        pos[1] + rng.gauss(0, sigma),
        pos[2] + rng.gauss(0, sigma / 2),
    )
    yaw_noise = rng.gauss(0, 0.01 + 0.2 * (1.0 - score))
    noisy_orn = p(
        "multiplyTransforms",
        (0, 0, 0),
        p("getQuaternionFromEuler", (0, 0, yaw_noise)),
        (0, 0, 0),
        orn,
    )[1]
    return pb.EstimatePoseResponse(
        object=name,
        pose=to_pose(noisy, noisy_orn),
        score=score,
        view_factor=view,
        distance_factor=dist_factor,
        visible_fraction=visible,
        in_tray=in_tray(*noisy),
    )

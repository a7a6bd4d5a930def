"""The cell's fixed facts: timing, the Panda's joints, the cubes and the tray.

Every other scene module reads these; none of them changes at run time.
"""

from __future__ import annotations

from dataclasses import dataclass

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
CUBE_SCALE = 0.8
CUBE_SIZE = 0.05 * CUBE_SCALE
TRAY_XY = (0.45, 0.38)
TRAY_SCALE = 0.5
TRAY_INNER = 0.23
TRAY_WALL = 0.064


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


def in_tray(x: float, y: float, z: float) -> bool:
    """Whether a point lies inside the tray's walls (for in_tray flags and input 3)."""
    half = TRAY_INNER / 2
    return (
        abs(x - TRAY_XY[0]) <= half
        and abs(y - TRAY_XY[1]) <= half
        and TABLE_TOP < z < TABLE_TOP + TRAY_WALL
    )

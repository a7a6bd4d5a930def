"""Motions (generators that advance simulated time in chunks) and the limits on moves.

A motion yields after every chunk of steps and returns its answer at the end, so its driver can
serve other calls, pace, or cancel (`close()`) between chunks.
"""

from __future__ import annotations

from collections.abc import Generator
from typing import TypeVar, cast

from btexec.world.errors import ErrorKind, WorldError

T = TypeVar("T")
Motion = Generator[None, None, T]

MAX_STEPS = 240_000
DEFAULT_MAX_STEPS = 2400
DEFAULT_TOLERANCE = 0.005
DEFAULT_JOINT_TOLERANCE = 0.01
ORIENTATION_TOLERANCE = 0.05
SETTLED_SPEED = 0.05
REACH_TOLERANCE = 0.005


def run_to_end(motion: Motion[T]) -> T:
    """Drive a motion to its end on the calling thread (for tests and scripts)."""
    while True:
        try:
            next(motion)
        except StopIteration as stop:
            return cast(T, stop.value)  # the generator's return value


def step_budget(max_steps: int) -> int:
    """A move's step budget: 0 means the default; more than MAX_STEPS is refused."""
    if max_steps == 0:
        return DEFAULT_MAX_STEPS
    if max_steps > MAX_STEPS:
        raise WorldError(
            ErrorKind.INVALID_ARGUMENT,
            f"max_steps must be at most {MAX_STEPS}, got {max_steps}",
        )
    return max_steps


def speed_factor(speed: float) -> float:
    """A move's fraction of the joints' maximum velocity: 0 means full speed."""
    if speed == 0:
        return 1.0
    if not (0 < speed <= 1):
        raise WorldError(ErrorKind.INVALID_ARGUMENT, f"speed must be in (0, 1], got {speed}")
    return speed

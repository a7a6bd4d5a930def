"""Fixtures for the world tests: a Scene driven on the test's thread, and helpers."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from btexec.v1 import world_pb2 as pb
from btexec.world import Scene


@pytest.fixture(scope="module")
def shared_scene() -> Iterator[Scene]:
    scene = Scene(0)
    yield scene
    scene.close()


@pytest.fixture
def scene(shared_scene: Scene) -> Scene:
    """A freshly reset scene (seed 0); building one costs ~0.3 s, resetting ~0.1 s."""
    shared_scene.reset(0)
    return shared_scene


def pose(x: float, y: float, z: float) -> pb.Pose:
    return pb.Pose(x=x, y=y, z=z)


def poses(scene: Scene) -> dict[str, bytes]:
    """Every object's pose, serialized: equal bytes means bit-for-bit equal poses."""
    return {o.name: o.pose.SerializeToString() for o in scene.list_objects().objects}

"""The tutorial's cell: a real executive (with its PyBullet world) and the robot skill server.

Every step of docs/tutorial.md starts the same two processes on free ports and stops them
when it ends, so each step file runs on its own: `.venv/bin/python examples/tutorial/<step>.py`.
The processes are started by examples/launch.py (the helper the tests use too).
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import grpc
from btexec.client import BT, NodeState, Operation, connect
from btexec.client.solution import Solution
from btexec.v1 import behavior_tree_pb2, world_pb2, world_pb2_grpc
from google.protobuf import struct_pb2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from launch import executive, skill_server

__all__ = [
    "SEED",
    "Cell",
    "empty_cell",
    "inject_fault",
    "robot_cell",
    "skill_server",
    "succeeded",
]

SEED = 0  # the world's seed: where the cubes start


@dataclass
class Cell:
    """A running cell: the client `solution` and the executive's WorldService."""

    solution: Solution
    world: world_pb2_grpc.WorldServiceStub

    def objects(self) -> list[world_pb2.WorldObject]:
        """The objects on the table (the world's own view, not the tree's)."""
        return list(self.world.ListObjects(world_pb2.ListObjectsRequest(), timeout=30).objects)

    def tray(self) -> world_pb2.Tray:
        return self.world.ListObjects(world_pb2.ListObjectsRequest(), timeout=30).tray


@contextlib.contextmanager
def empty_cell(seed: int = SEED) -> Iterator[str]:
    """An executive with its world and no skill server: yields its address."""
    with executive(extra=["--seed", str(seed)]) as address:
        yield address


@contextlib.contextmanager
def robot_cell(seed: int = SEED, fault_injection: bool = False) -> Iterator[Cell]:
    """An executive with its world and the robot skill server registered."""
    extra = ["--fault-injection"] if fault_injection else []
    with (
        skill_server("robot.py", *extra) as skills_address,
        executive(skills_address, extra=["--seed", str(seed)]) as address,
        grpc.insecure_channel(address) as channel,
    ):
        yield Cell(connect(address), world_pb2_grpc.WorldServiceStub(channel))


def inject_fault(solution: Solution, skill: str, code: int, times: int = 1) -> None:
    """Arms a fault drill: the next `times` calls of `skill` fail with `code`
    (the robot server's inject_fault skill, offered with --fault-injection)."""
    fault = struct_pb2.Struct()
    fault.update({"skill": skill, "code": code, "times": times})
    call = behavior_tree_pb2.BehaviorCall(skill_id="inject_fault")
    call.parameters.Pack(fault)
    solution.executive.run(BT.Task(call), timeout=30)


def succeeded(operation: Operation) -> list[str]:
    """The names of the nodes that succeeded, in the order of the operation's events (a node
    that ran twice is there twice): what ran, read from the event stream."""
    return [
        event.node_name
        for event in operation.history()
        if NodeState(event.new_state) is NodeState.SUCCEEDED
    ]

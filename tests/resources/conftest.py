"""Real processes for the equipment tests: the robot skill server (with its drills), an
executive serving the PyBullet world, and helpers that read the operations' events.

A drill stalls a robot skill (its calls wait, holding their resources, until unstall), so a
test holds the arm exactly as long as it needs: no sleeps, no timing."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import grpc
import pytest
from btexec.client import BT, connect
from btexec.client.solution import Solution
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import executive_pb2, executive_pb2_grpc
from google.protobuf import struct_pb2

from tests.support.processes import ServerProcess, executive_argv, skill_server_argv, started

S = bt_pb2.NodeState
Event = executive_pb2.NodeStateEvent


@pytest.fixture(scope="package")
def robot() -> Iterator[ServerProcess]:
    with started(skill_server_argv("robot.py", "--fault-injection")) as server:
        yield server


@pytest.fixture(scope="package")
def executive(robot: ServerProcess) -> Iterator[ServerProcess]:
    with started(executive_argv(robot.address, extra=["--seed", "3"])) as server:
        yield server


@pytest.fixture
def solution(executive: ServerProcess) -> Iterator[Solution]:
    solution = connect(executive.address)
    yield solution
    for skill in ("move_joints", "estimate_pose"):  # never leave a stalled skill behind
        drill(solution, "unstall", skill)


def drill(solution: Solution, name: str, skill: str) -> None:
    """stall / unstall a robot skill (drills take a Struct {skill})."""
    params = struct_pb2.Struct()
    params.update({"skill": skill})
    call = bt_pb2.BehaviorCall(skill_id=name)
    call.parameters.Pack(params)
    solution.executive.run(BT.Task(call), timeout=30)


def watch_until(
    address: str, operation: Any, wanted: Callable[[Event], bool], timeout: float = 60
) -> list[Event]:
    """The operation's events up to the first one `wanted` accepts (the deadline only turns
    a missing event into a failure instead of a hang)."""
    seen: list[Event] = []
    with grpc.insecure_channel(address) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        request = executive_pb2.WatchOperationRequest(name=operation.name)
        for event in stub.WatchOperation(request, timeout=timeout):
            seen.append(event)
            if wanted(event):
                return seen
    raise AssertionError(f"{operation.name} ended without the awaited event: {seen[-3:]}")


def all_events(address: str, operation: Any) -> list[Event]:
    """Every event of the operation's (ended) execution."""
    with grpc.insecure_channel(address) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        request = executive_pb2.WatchOperationRequest(name=operation.name)
        return list(stub.WatchOperation(request, timeout=60))


def node_is(name: str, state: int) -> Callable[[Event], bool]:
    return lambda e: e.node_name == name and e.new_state == state


def of_node(events: list[Event], name: str) -> list[Event]:
    return [e for e in events if e.node_name == name and not e.HasField("blackboard")]


def nanos(event: Event) -> int:
    return event.time.seconds * 1_000_000_000 + event.time.nanos


def held_interval(events: list[Event], name: str) -> tuple[int, int]:
    """When the Task held its resources: from its last RUNNING (it reserves in the same
    step as RUNNING, or leaves WAITING for RUNNING once granted) to its end, as event times."""
    mine = of_node(events, name)
    start = [e for e in mine if e.new_state == S.NODE_STATE_RUNNING][-1]
    end = mine[-1]
    assert end.new_state in (S.NODE_STATE_SUCCEEDED, S.NODE_STATE_FAILED), end
    return nanos(start), nanos(end)

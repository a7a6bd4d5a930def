"""End to end, real processes throughout: executive (world in-process) + robot skill server.

The demo tree puts every object in the tray (checked from WorldService poses), the same seed
gives the same final poses, each robot skill failure becomes a FAILED Task with a clear
message, and node-state events keep flowing while the arm moves.
"""

from __future__ import annotations

import importlib.util
import math
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import grpc
import pytest
from btexec.client import BT, ExecutionFailed, connect
from btexec.client.solution import Solution
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import executive_pb2, executive_pb2_grpc, world_pb2, world_pb2_grpc
from btexec.world.png import decode_png_size

from tests.support.processes import (
    PYTHON,
    REPO,
    ServerProcess,
    executive_argv,
    skill_server_argv,
    started,
)

SEED = 3


def _load_demo() -> ModuleType:
    spec = importlib.util.spec_from_file_location(
        "pick_and_place", REPO / "examples" / "pick_and_place.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["pick_and_place"] = module
    spec.loader.exec_module(module)
    return module


demo = _load_demo()


@pytest.fixture(scope="module")
def robot() -> Iterator[ServerProcess]:
    with started(skill_server_argv("robot.py")) as server:
        yield server


@pytest.fixture(scope="module")
def executive(robot: ServerProcess) -> Iterator[ServerProcess]:
    with started(executive_argv(robot.address, extra=["--seed", str(SEED)])) as server:
        yield server


@pytest.fixture
def world(executive: ServerProcess) -> Iterator[world_pb2_grpc.WorldServiceStub]:
    with grpc.insecure_channel(executive.address) as channel:
        stub = world_pb2_grpc.WorldServiceStub(channel)
        stub.Reset(world_pb2.ResetRequest(seed=SEED), timeout=30)
        yield stub


@pytest.fixture
def solution(executive: ServerProcess) -> Solution:
    return connect(executive.address)


def final_poses(world: world_pb2_grpc.WorldServiceStub) -> tuple[list[bytes], bool]:
    listed = world.ListObjects(world_pb2.ListObjectsRequest(), timeout=30)
    return (
        [o.pose.SerializeToString() for o in listed.objects],
        all(demo.in_tray(o, listed.tray) for o in listed.objects),
    )


def run_demo(address: str, out: Path | None = None) -> tuple[Any, Any]:
    solution = connect(address)
    tree = demo.build_tree(solution.skills, demo.Cell.read(address), out)
    return solution, solution.executive.run(tree, timeout=120)


def node_state(operation: Any, name: str) -> int:
    nodes = operation.update().find_nodes(name)
    assert len(nodes) == 1, name
    return int(nodes[0].state)


# ----------------------------------------------------------------------- the demo


def test_demo_puts_every_object_in_the_tray_and_repeats_from_its_seed(
    executive: ServerProcess,
    robot: ServerProcess,
    world: world_pb2_grpc.WorldServiceStub,
    tmp_path: Path,
) -> None:
    _, operation = run_demo(executive.address, tmp_path)
    poses, all_in = final_poses(world)
    assert all_in, poses
    # The recovery ran where the first look was poor, and no object was skipped.
    assert node_state(operation, "red_cube: look from above") == bt_pb2.NODE_STATE_SUCCEEDED
    assert node_state(operation, "green_cube: pick and place") == bt_pb2.NODE_STATE_SUCCEEDED
    before, after = (tmp_path / "before.png").read_bytes(), (tmp_path / "after.png").read_bytes()
    assert decode_png_size(before) == decode_png_size(after) == (640, 480)
    assert before != after

    # Same seed, same calls: the same final poses, bit for bit, after a reset ...
    world.Reset(world_pb2.ResetRequest(seed=SEED), timeout=30)
    run_demo(executive.address)
    assert final_poses(world) == (poses, True)
    # ... and in another executive process.
    with (
        started(executive_argv(robot.address, extra=["--seed", str(SEED)])) as other,
        grpc.insecure_channel(other.address) as channel,
    ):
        run_demo(other.address)
        assert final_poses(world_pb2_grpc.WorldServiceStub(channel)) == (poses, True)


def test_objects_already_in_the_tray_are_skipped(
    executive: ServerProcess, world: world_pb2_grpc.WorldServiceStub
) -> None:
    tray = world.ListObjects(world_pb2.ListObjectsRequest(), timeout=30).tray.pose
    placed = world.SetObjectPose(
        world_pb2.SetObjectPoseRequest(
            name="green_cube", pose=world_pb2.Pose(x=tray.x, y=tray.y + 0.07, z=tray.z + 0.03)
        ),
        timeout=30,
    )
    assert placed.in_tray
    solution, operation = run_demo(executive.address)
    assert node_state(operation, "green_cube: already in tray") == bt_pb2.NODE_STATE_SUCCEEDED
    assert node_state(operation, "green_cube: pick and place") == bt_pb2.NODE_STATE_ACCEPTED
    skipped = solution.executive.get_value(BT.BlackboardValue("skipped_green_cube"))
    assert getattr(skipped, "value", skipped) is True
    assert final_poses(world)[1]


# ----------------------------------------------------------------------- failure paths


def failed_task(solution: Solution, node: Any) -> executive_pb2.NodeFailure:
    with pytest.raises(ExecutionFailed) as failed:
        solution.executive.run(node, timeout=60)
    failure = failed.value.failure
    assert failure is not None
    return failure


def test_unreachable_pose_fails_the_task(
    solution: Solution, world: world_pb2_grpc.WorldServiceStub
) -> None:
    far = solution.skills.move_to_pose(pose={"x": 1.5, "y": 0.0, "z": 0.9})
    failure = failed_task(solution, BT.Task(far, name="reach too far"))
    assert failure.node_name == "reach too far"
    assert failure.failure_reason == bt_pb2.FAILURE_REASON_SKILL_ERROR
    assert "MoveRobot failed (OUT_OF_RANGE)" in failure.failure_message
    assert "out of reach" in failure.failure_message


def test_grasp_with_nothing_fails_the_task(
    solution: Solution, world: world_pb2_grpc.WorldServiceStub
) -> None:
    failure = failed_task(solution, BT.Task(solution.skills.grasp(), name="grasp air"))
    assert failure.node_name == "grasp air"
    assert failure.failure_reason == bt_pb2.FAILURE_REASON_SKILL_ERROR
    assert "grasp closed on nothing: no object between the fingers" in failure.failure_message


def test_unknown_object_fails_the_task(
    solution: Solution, world: world_pb2_grpc.WorldServiceStub
) -> None:
    look = solution.skills.estimate_pose(object="connector")
    failure = failed_task(solution, BT.Task(look, name="find connector"))
    assert failure.failure_reason == bt_pb2.FAILURE_REASON_SKILL_ERROR
    assert "unknown object 'connector'; the world has: blue_cube" in failure.failure_message


SLOW_TARGET = {"x": 0.3, "y": 0.35, "z": 0.8}


def arm_distance_to(world: world_pb2_grpc.WorldServiceStub, target: dict[str, float]) -> float:
    ee = world.GetRobotState(world_pb2.GetRobotStateRequest(), timeout=30).end_effector
    return math.dist((ee.x, ee.y, ee.z), (target["x"], target["y"], target["z"]))


def test_a_move_cancelled_by_its_timeout_fails_the_task_and_stops_the_arm(
    solution: Solution, world: world_pb2_grpc.WorldServiceStub
) -> None:
    slow = solution.skills.move_to_pose(pose=SLOW_TARGET, speed=0.005, max_steps=200_000)
    start = arm_distance_to(world, SLOW_TARGET)
    failure = failed_task(solution, BT.Task(slow, name="slow move", timeout=0.3))
    assert failure.failure_reason == bt_pb2.FAILURE_REASON_TIMEOUT
    assert failure.node_name == "slow move" and failure.failure_message
    # The arm moved, then stopped: stepping on does not bring it to the target.
    world.Step(world_pb2.StepRequest(steps=480), timeout=30)
    stopped = arm_distance_to(world, SLOW_TARGET)
    assert 0.05 < stopped < start


def test_cancelling_the_operation_during_a_move_stops_the_arm(
    solution: Solution, world: world_pb2_grpc.WorldServiceStub
) -> None:
    slow = solution.skills.move_to_pose(pose=SLOW_TARGET, speed=0.005, max_steps=200_000)
    start = arm_distance_to(world, SLOW_TARGET)
    operation = solution.executive.run_async(BT.Task(slow, name="slow move"))
    while arm_distance_to(world, SLOW_TARGET) > start - 0.01:
        pass  # until the arm is on its way
    operation.cancel(timeout=30)
    assert node_state(operation, "slow move") == bt_pb2.NODE_STATE_CANCELED
    world.Step(world_pb2.StepRequest(steps=480), timeout=30)
    assert arm_distance_to(world, SLOW_TARGET) > 0.05


# ----------------------------------------------------------------------- event latency


def test_events_keep_flowing_during_a_long_move(
    executive: ServerProcess, solution: Solution, world: world_pb2_grpc.WorldServiceStub
) -> None:
    skills = solution.skills
    reads = BT.Loop(max_times=400, name="read inputs")
    reads.set_do_child(skills.dio_read_input())
    move = BT.Task(
        skills.move_to_pose(pose=SLOW_TARGET, speed=0.01, max_steps=200_000), name="long move"
    )
    tree = BT.Parallel([move, reads], name="move while reading")
    during_move = 0  # other nodes' events between the move's RUNNING and its end, in order
    on_its_way: list[float] = []  # the arm's distance to the target as the 10th one arrived
    moving = threading.Event()
    operation = solution.executive.run_async(tree)

    def watch() -> None:
        nonlocal during_move
        with grpc.insecure_channel(executive.address) as channel:
            stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
            for event in stub.WatchOperation(
                executive_pb2.WatchOperationRequest(name=operation.name), timeout=120
            ):
                if event.node_name == "long move":
                    if event.new_state == bt_pb2.NODE_STATE_RUNNING:
                        moving.set()
                    else:
                        moving.clear()
                elif moving.is_set():
                    during_move += 1
                    if during_move == 10:
                        on_its_way.append(arm_distance_to(world, SLOW_TARGET))

    watcher = threading.Thread(target=watch)
    watcher.start()
    operation.wait(120)
    watcher.join(60)
    assert not watcher.is_alive()
    assert during_move > 50, f"only {during_move} events during the move"
    # The events reached the watcher while the arm was still on its way, not in a burst
    # after it arrived: an ordering of world and stream, read without a clock.
    assert arm_distance_to(world, SLOW_TARGET) < 0.01
    assert on_its_way and on_its_way[0] > 0.02, on_its_way


def test_demo_against_a_world_in_its_own_process(robot: ServerProcess) -> None:
    world_argv = [PYTHON, "-m", "btexec.world", "--listen", "127.0.0.1:0", "--seed", str(SEED)]
    with (
        started(world_argv) as world_process,
        started(
            executive_argv(robot.address, extra=["--world-address", world_process.address])
        ) as executive,
        grpc.insecure_channel(world_process.address) as channel,
    ):
        solution = connect(executive.address)
        tree = demo.build_tree(solution.skills, demo.Cell.read(world_process.address))
        solution.executive.run(tree, timeout=120)
        assert final_poses(world_pb2_grpc.WorldServiceStub(channel))[1]

"""The Flowstate selective-recovery pattern against the real PyBullet cell (issue 13).

Real processes: the executive (world in-process) and the robot skill server started with
--fault-injection. A Retry runs "pick" (look, open gripper, home) whose failure status goes
to `task_error`; the recovery Fallback matches it by (component, code): GRIPPER_JAMMED ->
open and re-home, OBJECT_NOT_FOUND -> re-scan from the survey pose, anything else -> a Fail.
Each branch is driven by a fault (inject_fault, or the world's motion switched off), and
which recovery ran is read from the operation's events. Also for-each over the three cubes'
estimate_pose results.
"""

from __future__ import annotations

import subprocess
from collections.abc import Iterator
from typing import Any

import grpc
import pytest
from btexec.client import BT, ExecutionFailed, connect
from btexec.client.solution import Solution
from btexec.examples.v1 import robot_pb2
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import executive_pb2, executive_pb2_grpc, world_pb2, world_pb2_grpc
from google.protobuf import struct_pb2

from tests.support.processes import (
    BTEXEC,
    ServerProcess,
    executive_argv,
    skill_server_argv,
    started,
)

SEED = 3
S = bt_pb2.NodeState
CUBES = ("red_cube", "green_cube", "blue_cube")


@pytest.fixture(scope="module")
def robot() -> Iterator[ServerProcess]:
    with started(skill_server_argv("robot.py", "--fault-injection")) as server:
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


def events(address: str, operation: Any) -> list[executive_pb2.NodeStateEvent]:
    with grpc.insecure_channel(address) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        request = executive_pb2.WatchOperationRequest(name=operation.name)
        return list(stub.WatchOperation(request, timeout=60))


def ended(stream: list[executive_pb2.NodeStateEvent], name: str) -> list[int]:
    """The end states a named node reached, in order."""
    finals = (S.NODE_STATE_SUCCEEDED, S.NODE_STATE_FAILED)
    return [e.new_state for e in stream if e.node_name == name and e.new_state in finals]


def inject(solution: Solution, skill: str, code: int, times: int = 1, after: int = 0) -> None:
    """Arm a fault in the robot skill server (inject_fault takes a Struct)."""
    fault = struct_pb2.Struct()
    fault.update({"skill": skill, "code": code, "times": times, "after": after})
    call = bt_pb2.BehaviorCall(skill_id="inject_fault")
    call.parameters.Pack(fault)
    solution.executive.run(BT.Task(call), timeout=30)


def recovery_tree(skills: Any) -> BT.Node:
    """test_build_selective_recovery_tree, on the robot's skills."""
    pick = BT.Sequence(
        [
            BT.Task(skills.estimate_pose(object="red_cube"), name="look"),
            BT.Task(skills.release(), name="open gripper"),
            BT.Task(skills.move_joints(named_pose="home"), name="home"),
        ],
        name="pick",
    )
    pick.on_failure.emit_extended_status_to("task_error")
    rehome = BT.Sequence(
        [BT.Task(skills.release()), BT.Task(skills.move_joints(named_pose="home"))],
        name="recover: open and re-home",
    )
    rescan = BT.Sequence(
        [
            BT.Task(skills.move_joints(named_pose="survey")),
            BT.Task(skills.estimate_pose(object="red_cube")),
        ],
        name="recover: re-scan",
    )
    recovery = BT.Fallback(
        tries=[
            BT.Fallback.Try(BT.ExtendedStatusMatch("task_error", code=2101), rehome),
            BT.Fallback.Try(
                BT.ExtendedStatusMatch("task_error", component="estimate_pose", code=2202),
                rescan,
            ),
            BT.Fallback.Try(None, BT.Fail("no recovery for this fault", name="give up")),
        ],
        name="recovery",
    )
    return BT.Retry(max_tries=3, child=pick, recovery=recovery, name="pick with recovery")


def status_of(operation: Any) -> bt_pb2.ExtendedStatus:
    """The ExtendedStatus the pick emitted (read back through BlackboardService)."""
    status = bt_pb2.ExtendedStatus()
    status.ParseFromString(operation.blackboard.get_message("task_error").SerializeToString())
    return status


BRANCHES = ("recover: open and re-home", "recover: re-scan", "give up")


def test_jammed_gripper_opens_and_rehomes(
    solution: Solution, executive: ServerProcess, world: Any
) -> None:
    inject(solution, "release", 2101)
    operation = solution.executive.run(recovery_tree(solution.skills), timeout=120)
    stream = events(executive.address, operation)
    assert [ended(stream, b) for b in BRANCHES] == [[S.NODE_STATE_SUCCEEDED], [], []]
    assert ended(stream, "pick") == [S.NODE_STATE_FAILED, S.NODE_STATE_SUCCEEDED]
    status = status_of(operation)
    assert (status.component, status.code, status.title) == ("release", 2101, "GRIPPER_JAMMED")
    assert "injected fault 2101 in release" in status.user_message


def test_object_not_found_rescans(solution: Solution, executive: ServerProcess, world: Any) -> None:
    inject(solution, "estimate_pose", 2202)
    operation = solution.executive.run(recovery_tree(solution.skills), timeout=120)
    stream = events(executive.address, operation)
    assert [ended(stream, b) for b in BRANCHES] == [[], [S.NODE_STATE_SUCCEEDED], []]


def test_blocked_motion_reaches_the_catch_all_and_fails(
    solution: Solution, executive: ServerProcess, world: world_pb2_grpc.WorldServiceStub
) -> None:
    world.SetMotionEnabled(world_pb2.SetMotionEnabledRequest(enabled=False), timeout=30)
    try:
        with pytest.raises(ExecutionFailed) as failed:
            solution.executive.run(recovery_tree(solution.skills), timeout=120)
    finally:
        world.SetMotionEnabled(world_pb2.SetMotionEnabledRequest(enabled=True), timeout=30)
    operation = failed.value.operation
    stream = events(executive.address, operation)
    assert [ended(stream, b) for b in BRANCHES] == [[], [], [S.NODE_STATE_FAILED]]
    status = status_of(operation)
    assert (status.component, status.code, status.title) == ("release", 2303, "MOTION_BLOCKED")
    assert failed.value.failure is not None and failed.value.failure.node_name == "give up"
    (retry,) = operation.update().find_nodes("pick with recovery")
    assert retry.failure_reason == bt_pb2.FAILURE_REASON_RECOVERY_FAILED


def for_each_tree(skills: Any, generator: str) -> BT.Node:
    """Estimate the three cubes, then for each estimate in `generator` move above it and
    append (index, object, where the gripper got) to `trace`."""
    item = BT.BlackboardValue("item", robot_pb2.ObjectPoseEstimate)
    above = BT.Task(
        skills.move_to_pose(pose=item.pose, offset_z=0.2, return_value_key="moved"),
        name="above",
    )
    note = BT.Data(
        blackboard_key="trace",
        cel_expression="trace + [{'index': index, 'object': item.object, "
        "'x': item.pose.x, 'ee_x': moved.end_effector.x, 'ee_y': moved.end_effector.y}]",
        name="note",
    )
    loop = BT.Loop(
        do_child=BT.Sequence([above, note]),
        for_each_generator_cel_expression=generator,
        for_each_value_key="item",
        loop_counter_key="index",
        name="each cube",
    )
    estimates = [
        BT.Task(skills.estimate_pose(object=c, return_value_key=f"est_{c}"), name=f"look {c}")
        for c in CUBES
    ]
    return BT.Sequence([*estimates, BT.Data(blackboard_key="trace", cel_expression="[]"), loop])


def test_for_each_visits_the_three_cubes_in_turn_and_reruns_with_new_data(
    solution: Solution, executive: ServerProcess, world: world_pb2_grpc.WorldServiceStub
) -> None:
    generator = "[est_red_cube, est_green_cube, est_blue_cube]"
    operation = solution.executive.run(for_each_tree(solution.skills, generator), timeout=180)
    first = trace_of(operation)
    assert [(t["index"], t["object"]) for t in first] == list(enumerate(CUBES))
    for entry in first:  # the gripper went above the item of that iteration
        assert abs(entry["ee_x"] - entry["x"]) < 0.02, entry
    # A rerun evaluates the generator again: after a reset with another seed the cubes
    # lie elsewhere, so the estimates (and the list) differ.
    world.Reset(world_pb2.ResetRequest(seed=SEED + 1), timeout=30)
    operation.rerun(timeout=180)
    second = trace_of(operation)
    assert [(t["index"], t["object"]) for t in second] == list(enumerate(CUBES))
    assert [t["x"] for t in second] != [t["x"] for t in first]


def trace_of(operation: Any) -> list[dict[str, Any]]:
    value = operation.blackboard.get_value("trace")
    return [{k: (int(v) if k == "index" else v) for k, v in entry.items()} for entry in value]


def test_for_each_over_an_empty_list_moves_nothing(
    solution: Solution, executive: ServerProcess, world: Any
) -> None:
    operation = solution.executive.run(for_each_tree(solution.skills, "[]"), timeout=120)
    assert ended(events(executive.address, operation), "above") == []
    assert trace_of(operation) == []


def test_for_each_failing_on_the_second_item_fails_the_loop(
    solution: Solution, executive: ServerProcess, world: Any
) -> None:
    inject(solution, "move_to_pose", 2303, after=1)  # the second move is blocked
    generator = "[est_red_cube, est_green_cube, est_blue_cube]"
    with pytest.raises(ExecutionFailed) as failed:
        solution.executive.run(for_each_tree(solution.skills, generator), timeout=180)
    operation = failed.value.operation
    stream = events(executive.address, operation)
    assert ended(stream, "above") == [S.NODE_STATE_SUCCEEDED, S.NODE_STATE_FAILED]
    (loop,) = operation.update().find_nodes("each cube")
    assert loop.state == S.NODE_STATE_FAILED
    assert loop.failure_message.startswith("item 1: ")
    assert "injected fault 2303 in move_to_pose" in loop.failure_message


def test_declared_errors_are_listed_by_btexec_skills_and_skill_help(
    solution: Solution, executive: ServerProcess
) -> None:
    shown = subprocess.run(
        [BTEXEC, "skills", "grasp", "--address", executive.address],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    assert "error 2101 GRIPPER_JAMMED: The gripper jaws stuck" in shown
    assert "2202 OBJECT_NOT_FOUND" in (solution.skills.estimate_pose.__doc__ or "")

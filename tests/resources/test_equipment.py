"""Equipment against real processes: the robot skill server, the executive and its PyBullet
world. Two Tasks needing the arm never hold it at once, whether in two operations or in one
Parallel; the later one is WAITING naming the holder (or, in FAIL mode, fails at once naming
it); a cancelled waiter leaves the queue; the camera, shared, runs alongside the arm.

Overlap is read from the events' order and times (ordering, never durations)."""

from __future__ import annotations

import itertools
from typing import Any

import pytest
from btexec.client import BT, ExecutionCanceled, ExecutionFailed
from btexec.client.solution import Solution
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import executive_pb2

from tests.resources.conftest import (
    S,
    all_events,
    drill,
    held_interval,
    node_is,
    of_node,
    watch_until,
)
from tests.support.processes import ServerProcess


def move(skills: Any, pose: str, name: str) -> BT.Node:
    return BT.Task(skills.move_joints(named_pose=pose), name=name)


def holder_text(operation: Any, node: str) -> str:
    """How a waiting or failing Task names the holder."""
    (found,) = operation.update().find_nodes(node)
    return f"held by {operation.name} tree '{operation.tree.tree_id}' node {found.id} '{node}'"


def test_two_operations_moving_the_arm_take_turns_and_the_second_waits_visibly(
    solution: Solution, executive: ServerProcess
) -> None:
    skills = solution.skills
    drill(solution, "stall", "move_joints")  # A's move holds the arm until unstall
    first = solution.executive.run_async(move(skills, "survey", "A to survey"))
    watch_until(executive.address, first, node_is("A to survey", S.NODE_STATE_RUNNING))
    second = solution.executive.run_async(move(skills, "home", "B to home"))
    seen = watch_until(executive.address, second, node_is("B to home", S.NODE_STATE_WAITING))
    waiting = seen[-1]
    assert waiting.old_state == S.NODE_STATE_RUNNING
    assert waiting.failure_message.startswith("waiting for arm 'panda' (slot arm) ")
    assert holder_text(first, "A to survey") in waiting.failure_message
    (node,) = second.update().find_nodes("B to home")  # GetOperation shows it too
    assert node.state == S.NODE_STATE_WAITING and "A to survey" in node.failure_message
    assert first.update().find_nodes("A to survey")[0].state == S.NODE_STATE_RUNNING
    drill(solution, "unstall", "move_joints")
    first.wait(60)
    second.wait(60)
    a_events, b_events = all_events(executive.address, first), all_events(executive.address, second)
    a_start, a_end = held_interval(a_events, "A to survey")
    b_start, b_end = held_interval(b_events, "B to home")
    assert a_start <= a_end <= b_start <= b_end  # B ran only after A ended
    assert [e.new_state for e in of_node(b_events, "B to home")] == [
        S.NODE_STATE_SELECTED,
        S.NODE_STATE_RUNNING,
        S.NODE_STATE_WAITING,
        S.NODE_STATE_RUNNING,
        S.NODE_STATE_SUCCEEDED,
    ]
    assert not any(e.new_state == S.NODE_STATE_WAITING for e in a_events)


def test_operations_looping_over_arm_moves_never_overlap(
    solution: Solution, executive: ServerProcess
) -> None:
    """No drill: three operations each move the arm four times, started together. Every
    move's hold (RUNNING to its end) is disjoint from every other's, across operations."""
    skills = solution.skills

    def moves(tag: str) -> BT.Node:
        return BT.Sequence(
            [
                move(skills, pose, f"{tag}{i} {pose}")
                for i, pose in enumerate(["survey", "home"] * 2)
            ]
        )

    operations = [solution.executive.run_async(moves(tag)) for tag in "XYZ"]
    intervals = []
    for operation in operations:
        operation.wait(120)
        events = all_events(executive.address, operation)
        names = {e.node_name for e in events if e.node_name and e.node_name[1:2].isdigit()}
        intervals += [(*held_interval(events, name), name) for name in names]
    assert len(intervals) == 12
    intervals.sort()
    for (_, end, name), (start, _, after) in itertools.pairwise(intervals):
        assert end <= start, f"{name} still held the arm when {after} began"


def test_fail_mode_fails_at_once_naming_the_holder(
    solution: Solution, executive: ServerProcess
) -> None:
    skills = solution.skills
    drill(solution, "stall", "move_joints")
    holding = solution.executive.run_async(move(skills, "survey", "holder"))
    watch_until(executive.address, holding, node_is("holder", S.NODE_STATE_RUNNING))
    impatient = BT.Task(
        skills.move_joints(named_pose="home").with_resources(conflict_handling_mode="FAIL"),
        name="impatient",
    )
    impatient.on_failure.emit_extended_status_to("conflict")
    with pytest.raises(ExecutionFailed) as failed:
        solution.executive.run(impatient, timeout=60)
    operation = failed.value.operation
    (node,) = operation.update().find_nodes("impatient")
    assert node.failure_reason == bt_pb2.FAILURE_REASON_RESOURCE_CONFLICT
    assert holder_text(holding, "holder") in node.failure_message
    assert "conflict_handling_mode FAIL" in node.failure_message
    status = bt_pb2.ExtendedStatus()
    status.ParseFromString(operation.blackboard.get_message("conflict").SerializeToString())
    assert (status.component, status.code, status.title) == ("btexec", 15, "RESOURCE_CONFLICT")
    assert holder_text(holding, "holder") in status.user_message
    events = all_events(executive.address, operation)
    assert not any(e.new_state == S.NODE_STATE_WAITING for e in events)
    assert holding.update().find_nodes("holder")[0].state == S.NODE_STATE_RUNNING
    drill(solution, "unstall", "move_joints")
    holding.wait(60)


def test_a_cancelled_waiter_leaves_the_queue(solution: Solution, executive: ServerProcess) -> None:
    skills = solution.skills
    drill(solution, "stall", "move_joints")
    holding = solution.executive.run_async(move(skills, "survey", "holds"))
    watch_until(executive.address, holding, node_is("holds", S.NODE_STATE_RUNNING))
    cancelled = solution.executive.run_async(move(skills, "home", "gives up"))
    watch_until(executive.address, cancelled, node_is("gives up", S.NODE_STATE_WAITING))
    behind = solution.executive.run_async(move(skills, "home", "behind"))
    seen = watch_until(executive.address, behind, node_is("behind", S.NODE_STATE_WAITING))
    assert holder_text(holding, "holds") in seen[-1].failure_message
    assert "queued behind" in seen[-1].failure_message and "'gives up'" in seen[-1].failure_message
    with pytest.raises(ExecutionCanceled):
        cancelled.cancel(timeout=60)
        cancelled.wait(60)
    states = [e.new_state for e in of_node(all_events(executive.address, cancelled), "gives up")]
    assert states[-3:] == [S.NODE_STATE_WAITING, S.NODE_STATE_CANCELING, S.NODE_STATE_CANCELED]
    (node,) = cancelled.update().find_nodes("gives up")  # no stale "waiting for" once CANCELED
    assert node.state == S.NODE_STATE_CANCELED and node.failure_message == ""
    drill(solution, "unstall", "move_joints")
    holding.wait(60)
    behind.wait(60)  # a cancelled waiter left in the queue would block it forever
    _, hold_end = held_interval(all_events(executive.address, holding), "holds")
    behind_start, _ = held_interval(all_events(executive.address, behind), "behind")
    assert hold_end <= behind_start


def test_a_parallel_of_two_arm_moves_serialises_while_the_camera_runs_alongside(
    solution: Solution, executive: ServerProcess
) -> None:
    skills = solution.skills
    drill(solution, "stall", "move_joints")
    tree = BT.Parallel(
        [
            move(skills, "survey", "first move"),
            move(skills, "home", "second move"),
            BT.Task(skills.estimate_pose(object="red_cube"), name="look"),
        ],
        name="together",
    )
    operation = solution.executive.run_async(tree)
    seen = watch_until(executive.address, operation, node_is("look", S.NODE_STATE_SUCCEEDED))
    waiting = [e for e in seen if e.new_state == S.NODE_STATE_WAITING]
    assert len(waiting) == 1  # one move holds the arm, the other waits for it
    waiter = waiting[0].node_name
    (holder,) = {"first move", "second move"} - {waiter}
    assert holder_text(operation, holder) in waiting[0].failure_message
    drill(solution, "unstall", "move_joints")
    operation.wait(60)
    events = all_events(executive.address, operation)

    def sequence(name: str, state: int, nth: int = -1) -> int:
        return [e.sequence for e in of_node(events, name) if e.new_state == state][nth]

    holder_end = sequence(holder, S.NODE_STATE_SUCCEEDED)
    assert holder_end < sequence(waiter, S.NODE_STATE_RUNNING, -1)  # serialised
    # The camera ran while a move held the arm: its whole call inside that hold.
    assert sequence(holder, S.NODE_STATE_RUNNING) < sequence("look", S.NODE_STATE_SUCCEEDED)
    assert sequence("look", S.NODE_STATE_SUCCEEDED) < holder_end
    assert not [e for e in of_node(events, "look") if e.new_state == S.NODE_STATE_WAITING]


def test_shared_camera_holders_run_together(solution: Solution, executive: ServerProcess) -> None:
    skills = solution.skills
    drill(solution, "stall", "estimate_pose")  # both calls wait at the drill, holding the camera
    tree = BT.Parallel(
        [
            BT.Task(skills.estimate_pose(object="red_cube"), name="look red"),
            BT.Task(skills.estimate_pose(object="blue_cube"), name="look blue"),
        ]
    )
    operation = solution.executive.run_async(tree)
    seen: list[str] = []

    def both_running(event: Any) -> bool:
        if event.new_state == S.NODE_STATE_RUNNING and event.node_name.startswith("look"):
            seen.append(event.node_name)
        return len(seen) == 2

    watch_until(executive.address, operation, both_running)
    drill(solution, "unstall", "estimate_pose")
    operation.wait(60)
    events = all_events(executive.address, operation)
    assert not [e for e in events if e.new_state == S.NODE_STATE_WAITING]
    ends = [e.sequence for e in events if e.new_state == S.NODE_STATE_SUCCEEDED and e.node_name]
    starts = [
        e.sequence
        for e in events
        if e.new_state == S.NODE_STATE_RUNNING and e.node_name.startswith("look")
    ]
    assert max(starts) < min(ends)  # both held the camera at once


def test_a_waiter_granted_while_its_operation_suspends_holds_without_moving(
    solution: Solution, executive: ServerProcess
) -> None:
    """Leaving WAITING is a node boundary: suspended meanwhile, the Task gives the arm back
    and holds with its operation (the arm is free for others); resumed, it moves."""
    skills = solution.skills
    drill(solution, "stall", "move_joints")
    holding = solution.executive.run_async(move(skills, "survey", "busy"))
    watch_until(executive.address, holding, node_is("busy", S.NODE_STATE_RUNNING))
    paused = solution.executive.run_async(move(skills, "home", "paused"))
    watch_until(executive.address, paused, node_is("paused", S.NODE_STATE_WAITING))
    paused.suspend()
    drill(solution, "unstall", "move_joints")
    holding.wait(60)
    seen = watch_until(
        executive.address,
        paused,
        lambda e: e.operation_state == executive_pb2.OPERATION_STATE_SUSPENDED,
    )
    assert [e.new_state for e in of_node(seen, "paused")][-1] == S.NODE_STATE_WAITING
    meanwhile = BT.Task(
        skills.move_joints(named_pose="survey").with_resources(conflict_handling_mode="FAIL"),
        name="meanwhile",
    )
    solution.executive.run(meanwhile, timeout=60)  # the suspended waiter holds nothing
    assert paused.update().find_nodes("paused")[0].state == S.NODE_STATE_WAITING
    paused.resume()
    paused.wait(60)
    events = all_events(executive.address, paused)
    suspended = [
        e.sequence for e in events if e.operation_state == executive_pb2.OPERATION_STATE_SUSPENDED
    ]
    ran = [e.sequence for e in of_node(events, "paused") if e.new_state == S.NODE_STATE_RUNNING]
    assert suspended and ran[-1] > suspended[-1]  # its move began only after the resume

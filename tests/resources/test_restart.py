"""A crash releases everything: reservations live in the executive's memory only. An
executive killed (-9) while one Task holds the arm and another waits for it comes back with
both operations FAILED (EXECUTIVE_RESTARTED) from the record, and the arm free at once."""

from __future__ import annotations

from pathlib import Path

from btexec.client import BT, connect
from btexec.client.states import OperationState
from btexec.v1 import behavior_tree_pb2 as bt_pb2

from tests.resources.conftest import S, all_events, drill, node_is, watch_until
from tests.support.processes import ServerProcess, executive_argv, started


def test_kill_9_while_holding_the_arm_releases_it_after_restart(
    robot: ServerProcess, tmp_path: Path
) -> None:
    argv = [*executive_argv(robot.address), "--db", str(tmp_path / "record.db")]
    argv.remove(":memory:")
    argv.remove("--db")  # the first --db (":memory:") is replaced by the file
    with started(argv) as first:
        solution = connect(first.address)
        skills = solution.skills
        drill(solution, "stall", "move_joints")
        holding = solution.executive.run_async(
            BT.Task(skills.move_joints(named_pose="survey"), name="holds")
        )
        watch_until(first.address, holding, node_is("holds", S.NODE_STATE_RUNNING))
        waiting = solution.executive.run_async(
            BT.Task(skills.move_joints(named_pose="home"), name="waits")
        )
        watch_until(first.address, waiting, node_is("waits", S.NODE_STATE_WAITING))
        first.process.kill()  # SIGKILL: no shutdown, nothing released by hand
        first.process.wait(30)
    with started(argv) as second:
        solution = connect(second.address)
        skills = solution.skills
        drill(solution, "unstall", "move_joints")  # the killed call's stall, for the next move
        for operation in (holding, waiting):  # the record ended both
            again = solution.executive.get_operation(operation.name)
            assert again.state == OperationState.FAILED
            assert again.failure is not None
            assert again.failure.failure_reason == bt_pb2.FAILURE_REASON_EXECUTIVE_RESTARTED
        after = BT.Task(
            skills.move_joints(named_pose="home").with_resources(conflict_handling_mode="FAIL"),
            name="after restart",
        )
        done = solution.executive.run(after, timeout=60)  # FAIL mode: the arm is free
        states = [e.new_state for e in all_events(second.address, done) if e.node_name]
        assert S.NODE_STATE_WAITING not in states and states[-1] == S.NODE_STATE_SUCCEEDED

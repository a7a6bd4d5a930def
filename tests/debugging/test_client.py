"""The client's debugging API against real processes: node.set_breakpoint,
node.disable_execution, executive.run(step_wise=True), operation.resume(mode=...),
operation.add_breakpoint / disable_node (issue 12)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from btexec.client import BT, ExecutionFailed, InvalidRequest, OperationState, Solution, connect
from btexec.v1 import behavior_tree_pb2 as bt_pb2

from tests.integration.conftest import Cell


@pytest.fixture(scope="module")
def solution(cell: Cell) -> Iterator[Solution]:
    """A client of the package's executive (tests/debugging/conftest.py)."""
    with connect(cell.executive.address) as solution:
        yield solution


def _state(operation_nodes: list[bt_pb2.Node]) -> int:
    (node,) = operation_nodes
    return node.state


def test_a_breakpoint_set_on_a_node_stops_run_and_resume_goes_on(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    second = BT.Task(skills.noop(), name="second").set_breakpoint(BT.BreakpointType.BEFORE)
    tree = BT.Sequence([BT.Task(skills.noop(), name="first"), second, skills.noop()])
    assert tree.proto().sequence.children[1].decorators.breakpoint == bt_pb2.BREAKPOINT_TYPE_BEFORE
    operation = executive.run(tree, timeout=30)
    assert operation.state is OperationState.SUSPENDED
    assert _state(operation.find_nodes("second")) == bt_pb2.NODE_STATE_SELECTED
    assert operation.breakpoints()[0].type == bt_pb2.BREAKPOINT_TYPE_BEFORE
    operation.resume()
    assert operation.wait(timeout=30).state is OperationState.SUCCEEDED


def test_step_wise_run_and_resume_modes(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    tree = BT.Sequence([BT.Task(skills.noop(), name=f"t{i}") for i in range(3)], name="steps")
    operation = executive.run(tree, step_wise=True, timeout=30)
    assert operation.state is OperationState.SUSPENDED  # before the Sequence
    operation.resume(mode=BT.ResumeMode.STEP).wait(timeout=30)
    assert _state(operation.update().find_nodes("t0")) == bt_pb2.NODE_STATE_SELECTED
    operation.resume(mode=BT.ResumeMode.STEP).wait(timeout=30)
    assert _state(operation.update().find_nodes("t0")) == bt_pb2.NODE_STATE_SUCCEEDED
    assert _state(operation.find_nodes("t1")) == bt_pb2.NODE_STATE_SELECTED
    operation.resume(mode=BT.ResumeMode.CONTINUE)
    assert operation.wait(timeout=30).state is OperationState.SUCCEEDED


def test_disable_execution_and_run_time_breakpoints_by_name(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    off = BT.Task(skills.fail(message="never"), name="off").disable_execution()
    stop = BT.Task(skills.noop(), name="stop").set_breakpoint("after")
    tree = BT.Sequence([off, stop, BT.Task(skills.noop(), name="last")])
    operation = executive.run(tree, timeout=30)
    assert operation.state is OperationState.SUSPENDED
    (skipped,) = operation.find_nodes("off")
    assert skipped.state == bt_pb2.NODE_STATE_SUCCEEDED
    assert skipped.failure_reason == bt_pb2.FAILURE_REASON_DISABLED
    operation.add_breakpoint("last", BT.BreakpointType.BEFORE)
    operation.disable_node("last", BT.DisabledResultState.SUCCEEDED)
    with pytest.raises(InvalidRequest, match="no node of operation"):
        operation.add_breakpoint("missing", BT.BreakpointType.BEFORE)
    operation.resume().wait(timeout=30)
    assert operation.state is OperationState.SUSPENDED  # the run-time breakpoint on "last"
    operation.resume()
    assert operation.wait(timeout=30).state is OperationState.SUCCEEDED
    (last,) = operation.find_nodes("last")
    assert last.failure_reason == bt_pb2.FAILURE_REASON_DISABLED
    assert BT.Task(skills.noop()).disable_execution().enable_execution().proto().decorators == (
        bt_pb2.Decorators()
    )


def test_restart_from_a_failed_node_keeps_the_blackboard(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    first = BT.Task(skills.echo(text="kept"), name="first")
    flaky = BT.Task(skills.fail_n_times(n=1, tag="client-restart"), name="flaky")
    operation = executive.run_async(BT.Sequence([first, flaky, BT.Task(skills.noop(), name="z")]))
    with pytest.raises(ExecutionFailed):
        operation.wait(timeout=30)
    operation.restart_from("flaky")
    assert operation.wait(timeout=30).state is OperationState.SUCCEEDED
    (done,) = operation.update().find_nodes("first")
    assert done.failure_message == "counted as done: before the restart node"
    assert operation.metadata.execution == 2


def test_executive_run_restarts_an_operation_from_start_node(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    said = skills.echo(text="kept")
    first = BT.Task(said, name="first")
    flaky = BT.Task(skills.fail_n_times(n=1, tag="client-run-restart"), name="flaky")
    tree = BT.Sequence([first, flaky, BT.Task(skills.noop(), name="z")])
    with pytest.raises(InvalidRequest, match="pass the operation"):
        executive.run(tree, start_node="flaky")  # a new tree has nothing to restart
    with pytest.raises(ExecutionFailed):
        executive.run(tree)
    operation = executive.operation
    again = executive.run(operation, start_node="flaky", timeout=30)
    assert again is operation and again.state is OperationState.SUCCEEDED
    assert operation.metadata.execution == 2
    (done,) = operation.update().find_nodes("first")
    assert done.failure_message == "counted as done: before the restart node"
    assert said.result is not None
    assert operation.get_value(said.result).text == "kept"  # kept by default for a restart
    # None: the latest operation; recover_from_nodes is Flowstate's name for the same.
    assert executive.run(None, recover_from_nodes=["z"], timeout=30) is operation
    assert operation.metadata.execution == 3
    with pytest.raises(InvalidRequest, match="not both"):
        executive.run(operation, start_node="z", recover_from_nodes=["z"])
    # Neither: from the top, the blackboard cleared (kept only when asked).
    assert executive.run(operation, timeout=30).state is OperationState.SUCCEEDED
    assert operation.metadata.execution == 4
    assert not [n for n in operation.find_nodes("first") if n.failure_message]


def test_executive_run_restarts_a_suspended_operation(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    last = BT.Task(skills.noop(), name="last")
    last.set_breakpoint(BT.BreakpointType.BEFORE)
    one, two = BT.Task(skills.noop(), name="one"), BT.Task(skills.noop(), name="two")
    tree = BT.Sequence([one, two, last])
    operation = executive.run(tree, timeout=30)
    assert operation.state is OperationState.SUSPENDED  # at 'last'
    executive.run(operation, start_node="two", timeout=30)  # ends execution 1, runs from 'two'
    assert (operation.state, operation.metadata.execution) == (OperationState.SUSPENDED, 2)
    (held,) = operation.update().find_nodes("last")
    assert held.state == bt_pb2.NODE_STATE_SELECTED  # its breakpoint again
    (done,) = operation.find_nodes("one")
    assert done.failure_message == "counted as done: before the restart node"
    operation.resume()
    assert operation.wait(timeout=30).state is OperationState.SUCCEEDED

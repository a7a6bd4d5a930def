"""A called tree's nodes are nodes of the operation: a breakpoint on one inside a call holds
the operation there (its scope half written), and resuming finishes the call (real
processes)."""

from __future__ import annotations

import grpc
from btexec.client import BT
from btexec.client.solution import Solution
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import blackboard_pb2, blackboard_pb2_grpc, executive_pb2, executive_pb2_grpc

from tests.support.processes import ServerProcess

from .trees import register_greet, task_calling, tree_of

OP = executive_pb2.OperationState


def test_a_breakpoint_inside_a_call_suspends_there_and_resume_finishes_it(
    solution: Solution, executive: ServerProcess
) -> None:
    register_greet(solution)
    pause = next(
        child.id
        for child in solution.executive.get_tree("greet").tree.root.sequence.children
        if child.name == "pause"
    )
    call = task_calling("greet", 1, "greet ada", name="'ada'", times="7")
    call.task.call_behavior.return_value_name = "hello"
    tree = tree_of(call, tree_id="debugged")
    scope = "debugged-1-greet"
    with grpc.insecure_channel(executive.address) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        board = blackboard_pb2_grpc.BlackboardServiceStub(channel)
        created = stub.CreateOperation(
            executive_pb2.CreateOperationRequest(behavior_tree=tree), timeout=30
        )
        stub.CreateBreakpoint(
            executive_pb2.CreateBreakpointRequest(
                name=created.name,
                breakpoint=bt_pb2.Breakpoint(
                    tree_id=scope, node_id=pause, type=bt_pb2.BREAKPOINT_TYPE_BEFORE
                ),
            ),
            timeout=30,
        )
        stub.StartOperation(executive_pb2.StartOperationRequest(name=created.name), timeout=30)
        watch = stub.WatchOperation(
            executive_pb2.WatchOperationRequest(name=created.name), timeout=60
        )
        for event in watch:
            if event.operation_state == OP.OPERATION_STATE_SUSPENDED:
                break
        else:
            raise AssertionError("the operation never suspended")
        watch.cancel()
        listed = board.ListValues(
            blackboard_pb2.ListValuesRequest(operation=created.name), timeout=30
        )
        keys = {value.key for value in listed.values}
        assert f"{scope}/said" in keys and f"{scope}/seen" not in keys and "hello" not in keys
        stub.ResumeOperation(executive_pb2.ResumeOperationRequest(name=created.name), timeout=30)
    done = solution.executive.get_operation(created.name).wait(60)
    assert done.get_value("hello.seen") == "ada" and done.get_value("hello.number") == 7.0


def test_a_restart_from_a_node_inside_a_call_keeps_the_calls_scope(solution: Solution) -> None:
    """Restarting from `note` (inside the call) skips `say` as done: `note` reads the `said`
    that `say` wrote in the call's scope in the execution before."""
    greet = register_greet(solution)
    call = greet(name="ada", times=3, return_value_key="hello")
    tree = BT.BehaviorTree("restarted", BT.Task(call, name="greet ada"), tree_id="restarted")
    first = solution.executive.run(tree, timeout=60)
    assert first.get_value("hello.seen") == "ada"
    note = next(
        child.id
        for child in solution.executive.get_tree("greet").tree.root.sequence.children
        if child.name == "note"
    )
    again = solution.executive.run(first, start_node=("restarted-1-greet", note), timeout=60)
    assert again.get_value("hello.seen") == "ada" and again.get_value("hello.number") == 3.0
    events = again.history()
    last = max(e.execution for e in events)
    said = [e for e in events if e.execution == last and e.node_name == "say"]
    assert said and said[-1].failure_message == "counted as done: before the restart node"

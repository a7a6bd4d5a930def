"""Calling a registered tree like a skill: parameters, assignments, return_value_name, a
blackboard scope per call, and the client's catalog (against real processes)."""

from __future__ import annotations

from typing import Any

import grpc
import pytest
from btexec.client import BT
from btexec.client.solution import Solution
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import blackboard_pb2, blackboard_pb2_grpc, executive_pb2, executive_pb2_grpc

from tests.support.processes import ServerProcess

from .trees import register_greet

S = bt_pb2.NodeState


def test_a_registered_tree_is_in_the_catalog_with_typed_parameters_and_result(
    solution: Solution,
) -> None:
    greet = register_greet(solution)
    assert "greet" in solution.skills
    assert greet.parameter_names() == ["name", "times"]
    assert greet.info.parameter_class.DESCRIPTOR.full_name == "btexec.trees.greet.Parameters"
    assert greet.info.return_type is not None
    assert [f.name for f in greet.info.return_type.fields] == ["text", "number", "seen"]
    assert "Echo a name, pause" in (greet.__doc__ or "")
    call = solution.skills.greet(name="ada", times=2, return_value_key="hello")
    assert str(call.result.text) == "hello.text"
    with pytest.raises(AttributeError, match="nope"):
        _ = call.result.nope  # the result is typed: a typo fails where it is written


def test_one_tree_called_three_times_in_one_operation_each_with_its_own_scope_and_result(
    solution: Solution, executive: ServerProcess
) -> None:
    register_greet(solution)
    skills = solution.skills
    calls = [
        skills.greet(name="ada", times=1, return_value_key="first"),
        skills.greet(name=BT.CelExpression("'bob'"), times=2, return_value_key="second"),
        skills.greet(name="cy", times=3, return_value_key="third"),
    ]
    # Two at once in a Parallel (their scopes would clash on `said`), then a third.
    tree = BT.Sequence(
        [
            BT.Parallel([BT.Task(calls[0], name="a"), BT.Task(calls[1], name="b")], name="both"),
            BT.Task(calls[2], name="c"),
        ],
        name="three greetings",
    )
    operation = solution.executive.run(tree, timeout=60)
    got = [
        (
            operation.get_value(f"{key}.text"),
            operation.get_value(f"{key}.number"),
            operation.get_value(f"{key}.seen"),
        )
        for key in ("first", "second", "third")
    ]
    assert got == [("ada", 1.0, "ada"), ("bob", 2.0, "bob"), ("cy", 3.0, "cy")]
    # Each call ran its own copy of the tree, whose tree id is also its scope.
    with grpc.insecure_channel(executive.address) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        request = executive_pb2.WatchOperationRequest(name=operation.name)
        events = list(stub.WatchOperation(request, timeout=60))
        board = blackboard_pb2_grpc.BlackboardServiceStub(channel)
        listed = board.ListValues(
            blackboard_pb2.ListValuesRequest(operation=operation.name), timeout=30
        )
    said_trees = sorted({e.tree_id for e in events if e.node_name == "say"})
    assert len(said_trees) == 3 and all(t.endswith("-greet") for t in said_trees), said_trees
    names = {v.key for v in listed.values}
    for scope in said_trees:
        assert {f"{scope}/params", f"{scope}/said", f"{scope}/seen"} <= names, names
    # Inside, `params` was the call's own: read it back under the scoped name.
    boards: list[Any] = [operation.blackboard.get_message(f"{s}/params") for s in said_trees]
    params = {board.name for board in boards}
    assert params == {"ada", "bob", "cy"}
    # Nothing of the calls' scopes leaked into the caller's.
    assert not {"said", "seen", "params"} & names


def test_a_failure_inside_a_call_carries_its_status_out_for_a_selective_recovery(
    solution: Solution,
) -> None:
    """The inner skill's SkillError (component = skill id, its code) is what a status_match
    around the call matches: the recovery for code 42 runs, not the catch-all."""
    from btexec.client.trees import PARAMS

    broken = solution.register_tree(
        BT.BehaviorTree(
            "broken",
            BT.Task(solution.skills.fail(message=PARAMS.why, code=42), name="inner fail"),
            tree_id="broken",
        ),
        parameters={"why": "string"},
    )
    call = BT.Task(broken(why=BT.CelExpression("'jammed'")), name="call broken")
    call.on_failure.emit_extended_status_to("call_error")
    recovery = BT.Fallback(
        tries=[
            BT.Fallback.Try(
                BT.ExtendedStatusMatch("call_error", component="fail", code=42),
                BT.Data(blackboard_key="recovered", cel_expression="call_error.user_message"),
            ),
            BT.Fallback.Try(None, BT.Fail("no recovery", name="give up")),
        ],
        name="recovery",
    )
    operation = solution.executive.run(
        BT.Fallback(tries=[BT.Fallback.Try(None, call), BT.Fallback.Try(None, recovery)]),
        timeout=60,
    )
    assert "jammed" in operation.get_value("recovered")
    status: Any = operation.blackboard.get_message("call_error")
    assert (status.component, status.code) == ("fail", 42)
    assert "inner fail" in status.debug_message  # the node where it began, inside the call

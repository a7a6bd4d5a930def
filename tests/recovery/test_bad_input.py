"""Bad issue-13 input through a real executive: CreateOperation refuses it with
INVALID_ARGUMENT naming the field; run-time problems fail the node that met them."""

from __future__ import annotations

from collections.abc import Iterator

import grpc
import pytest
from btexec.client import BT, ExecutionFailed, connect
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2, executive_pb2_grpc

from tests.support.processes import ServerProcess, executive_argv, started


@pytest.fixture(scope="module")
def executive() -> Iterator[ServerProcess]:
    with started(executive_argv()) as server:
        yield server


def create(address: str, root: bt.Node) -> grpc.RpcError:
    tree = bt.BehaviorTree(name="bad", root=root)
    with grpc.insecure_channel(address) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        with pytest.raises(grpc.RpcError) as error:
            stub.CreateOperation(
                executive_pb2.CreateOperationRequest(behavior_tree=tree), timeout=30
            )
    return error.value


def for_each_loop(**fields: object) -> bt.Node:
    loop = bt.LoopNode(**fields)  # type: ignore[arg-type]
    loop.do.CopyFrom(bt.Node(id=2, fail=bt.FailNode()))
    return bt.Node(id=1, name="each", loop=loop)


@pytest.mark.parametrize(
    ("root", "message"),
    [
        (
            for_each_loop(
                max_times=2,
                for_each=bt.ForEach(generator_cel_expression="[1]", value_blackboard_key="v"),
            ),
            "root.loop.max_times: cannot be combined with for_each",
        ),
        (
            for_each_loop(
                for_each=bt.ForEach(generator_cel_expression="'abc'", value_blackboard_key="v")
            ),
            "root.loop.for_each.generator_cel_expression: generator \"'abc'\" is string, "
            "not a list",
        ),
        (
            for_each_loop(for_each=bt.ForEach(generator_cel_expression="[1]")),
            "root.loop.for_each.value_blackboard_key: missing",
        ),
        (
            bt.Node(
                id=1,
                fail=bt.FailNode(),
                decorators=bt.Decorators(
                    condition=bt.Condition(status_match=bt.ExtendedStatusMatch(code=3))
                ),
            ),
            "root.decorators.condition.status_match.blackboard_key: missing",
        ),
    ],
)
def test_create_operation_refuses_with_the_field(
    executive: ServerProcess, root: bt.Node, message: str
) -> None:
    error = create(executive.address, root)
    assert error.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert message in (error.details() or "")


def test_run_time_errors_name_the_node(executive: ServerProcess) -> None:
    solution = connect(executive.address)
    gated = BT.Data(blackboard_key="x", cel_expression="1", name="gated")
    gated.set_decorators(BT.Decorators(BT.ExtendedStatusMatch("task_error", code=2101)))
    with pytest.raises(ExecutionFailed) as failed:
        solution.executive.run(gated, timeout=30)
    assert "node 'gated'" in str(failed.value)
    assert "status_match: blackboard key 'task_error' is not set" in str(failed.value)
    loop = BT.Loop(
        do_child=BT.Fail("never"),
        for_each_generator_cel_expression="m",
        for_each_value_key="v",
        name="each",
    )
    with pytest.raises(ExecutionFailed) as failed:
        solution.executive.run([BT.Data(blackboard_key="m", cel_expression="{'a': 1}"), loop])
    assert "node 'each'" in str(failed.value)
    assert "for_each generator 'm' is map, not a list" in str(failed.value)

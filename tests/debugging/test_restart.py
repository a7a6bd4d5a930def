"""Restart from a node (recovery_nodes) keeping the blackboard, counters restored (issue 12)."""

from __future__ import annotations

import grpc
import pytest
from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import blackboard_pb2 as bb
from btexec.v1 import executive_pb2 as ex
from google.protobuf import wrappers_pb2

from tests.integration.conftest import Cell
from tests.integration.trees import Counter, echo, seq, task, tree

from .session import Session

DONE = "counted as done: before the restart node"


def flaky(ids: Counter, tag: str, name: str, n: int = 1) -> bt.Node:
    """Fails its first n calls for the tag (the skill server counts them), then succeeds."""
    return task(ids, "fail_n_times", basic_pb2.FailNTimesParams(n=n, tag=tag), name=name)


def data(ids: Counter, name: str, key: str, expression: str) -> bt.Node:
    write = bt.DataNode.CreateOrUpdate(blackboard_key=key, cel_expression=expression)
    return bt.Node(id=ids(), name=name, data=bt.DataNode(create_or_update=write))


def _value(cell: Cell, session: Session, key: str) -> bb.BlackboardValue:
    return cell.board.GetValue(bb.GetValueRequest(operation=session.name, key=key))


def _int(cell: Cell, session: Session, key: str) -> int:
    value = wrappers_pb2.Int64Value()
    _value(cell, session, key).value.Unpack(value)
    return value.value


def test_restart_from_a_failed_task_runs_it_and_the_rest_never_the_first(cell: Cell) -> None:
    ids = Counter()
    root = seq(
        ids,
        task(ids, "echo", echo("from A"), key="a_result", name="A"),
        flaky(ids, "restart-seq", "B"),
        task(ids, "noop", name="C"),
        name="root",
    )
    session = Session(cell, tree(root))
    session.start()
    assert session.until_stop()[-4:] == [
        ("B", "RUNNING"),
        ("B", "FAILED"),
        ("root", "FAILED"),
        ("op", "FAILED"),
    ]
    tree_id = session.metadata().behavior_tree.tree_id
    session.restart((tree_id, 2))  # B, its skill now fixed (its second call succeeds)
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("root", "SELECTED"),
        ("root", "RUNNING"),
        ("A", "SELECTED"),
        ("A", "SUCCEEDED"),  # done before B: not run
        ("B", "SELECTED"),
        ("B", "RUNNING"),
        ("B", "SUCCEEDED"),
        ("C", "SELECTED"),
        ("C", "RUNNING"),
        ("C", "SUCCEEDED"),
        ("root", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]
    metadata = session.metadata()
    assert metadata.execution == 2
    assert metadata.behavior_tree.root.sequence.children[0].failure_message == DONE
    result = basic_pb2.EchoResult()
    _value(cell, session, "a_result").value.Unpack(result)
    assert result.text == "from A"  # the blackboard was kept


def test_restart_inside_a_retry_restores_its_counter(cell: Cell) -> None:
    ids = Counter()
    body = seq(
        ids, flaky(ids, "restart-retry", "try", n=2), data(ids, "seen", "seen", "rt"), name="body"
    )
    retry = bt.Node(
        id=ids(),
        name="retry",
        retry=bt.RetryNode(child=body, max_tries=2, retry_counter_key="rt"),
    )
    session = Session(cell, tree(retry))
    session.start()
    first = session.until_stop()
    assert first[-3:] == [("body", "FAILED"), ("retry", "FAILED"), ("op", "FAILED")]
    assert first.count(("try", "RUNNING")) == 2
    tree_id = session.metadata().behavior_tree.tree_id
    session.restart((tree_id, 1))  # the flaky Task: its third call succeeds
    assert session.until_stop() == [  # the second try again: its counter as it stood
        ("op", "RUNNING"),
        ("retry", "SELECTED"),
        ("retry", "RUNNING"),
        ("body", "SELECTED"),
        ("body", "RUNNING"),
        ("try", "SELECTED"),
        ("try", "RUNNING"),
        ("try", "SUCCEEDED"),
        ("seen", "SELECTED"),
        ("seen", "RUNNING"),
        ("seen", "SUCCEEDED"),
        ("body", "SUCCEEDED"),
        ("retry", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]
    assert _int(cell, session, "seen") == 1  # the second try's counter, as it stood


def test_restart_inside_a_loop_resumes_its_iteration(cell: Cell) -> None:
    ids = Counter()
    step = task(
        ids,
        "fail_n_times",
        assign={"tag": '"restart-loop-" + string(i)', "n": "i == 2 ? 1 : 0"},
        name="step",
    )
    body = seq(ids, step, data(ids, "seen", "seen", "i"), name="body")
    loop = bt.Node(
        id=ids(), name="loop", loop=bt.LoopNode(do=body, max_times=4, loop_counter_key="i")
    )
    session = Session(cell, tree(loop))
    session.start()
    first = session.until_stop()
    assert first[-1] == ("op", "FAILED")
    assert first.count(("step", "RUNNING")) == 3  # iterations 0, 1, 2 (failed)
    tree_id = session.metadata().behavior_tree.tree_id
    session.restart((tree_id, 1))
    iteration = [
        ("body", "SELECTED"),
        ("body", "RUNNING"),
        ("step", "SELECTED"),
        ("step", "RUNNING"),
        ("step", "SUCCEEDED"),
        ("seen", "SELECTED"),
        ("seen", "RUNNING"),
        ("seen", "SUCCEEDED"),
        ("body", "SUCCEEDED"),
    ]
    assert session.until_stop() == [  # iterations 2 and 3 only
        ("op", "RUNNING"),
        ("loop", "SELECTED"),
        ("loop", "RUNNING"),
        *iteration,
        *iteration,
        ("loop", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]
    assert _int(cell, session, "seen") == 3


def test_bad_restarts_are_refused_naming_what_is_wrong(cell: Cell) -> None:
    ids = Counter()
    left = seq(ids, task(ids, "noop", name="l1"), task(ids, "noop", name="l2"), name="left")
    right = seq(ids, task(ids, "noop", name="r1"), name="right")
    both = bt.Node(id=ids(), name="both", parallel=bt.ParallelNode(children=[left, right]))
    session = Session(cell, tree(seq(ids, both, name="root")))
    tree_id = session.metadata().behavior_tree.tree_id

    def refused(code: grpc.StatusCode, text: str, *nodes: tuple[str, int]) -> None:
        with pytest.raises(grpc.RpcError) as error:
            session.restart(*nodes)
        assert error.value.code() == code
        assert text in str(error.value.details())

    refused(grpc.StatusCode.FAILED_PRECONDITION, "has not run yet", (tree_id, 1))
    session.add_breakpoint(tree_id, 3, bt.BREAKPOINT_TYPE_BEFORE)  # stop at 'left'
    session.start()
    assert session.until_stop()[-1] == ("op", "SUSPENDED", "left", "breakpoint BEFORE")
    cell.ops.DeleteAllBreakpoints(ex.DeleteAllBreakpointsRequest(name=session.name))
    session.resume()
    assert session.until_stop()[-1] == ("op", "SUCCEEDED")
    refused(grpc.StatusCode.INVALID_ARGUMENT, "no node 1 in tree 'elsewhere'", ("elsewhere", 1))
    refused(
        grpc.StatusCode.INVALID_ARGUMENT,
        f"are both under sequence node 'left' (id 3) of tree '{tree_id}': at most one per "
        "Parallel branch",
        (tree_id, 1),
        (tree_id, 2),
    )
    refused(
        grpc.StatusCode.INVALID_ARGUMENT, "is inside node 'left' (id 3)", (tree_id, 1), (tree_id, 3)
    )
    session.restart((tree_id, 2), (tree_id, 4))  # one per Parallel branch: fine
    events = session.until_stop()
    assert events[-1] == ("op", "SUCCEEDED")
    assert ("l1", "SUCCEEDED") in events and ("l1", "RUNNING") not in events
    assert ("l2", "RUNNING") in events and ("r1", "RUNNING") in events


def test_restart_from_a_suspended_operation_ends_that_execution_then_runs_from_the_node(
    cell: Cell,
) -> None:
    ids = Counter()
    c = task(ids, "noop", name="C")  # node 1; A is 2, B 3, the Sequence 4
    c.decorators.breakpoint = bt.BREAKPOINT_TYPE_BEFORE
    root = seq(
        ids,
        task(ids, "echo", echo("from A"), key="a_result", name="A"),
        task(ids, "echo", assign={"text": '"B saw " + a_result.text'}, key="b_result", name="B"),
        c,
        name="root",
    )
    session = Session(cell, tree(root))
    session.start()
    assert session.until_stop()[-3:] == [
        ("B", "SUCCEEDED"),
        ("C", "SELECTED"),
        ("op", "SUSPENDED", "C", "breakpoint BEFORE"),
    ]
    tree_id = session.metadata().behavior_tree.tree_id
    # A bad restart leaves the suspension as it was.
    with pytest.raises(grpc.RpcError) as refused:
        session.restart(("elsewhere", 2), follow=False)
    assert refused.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert session.metadata().state == ex.OPERATION_STATE_SUSPENDED
    answer = session.restart((tree_id, 3), follow=False)  # back to B, from the breakpoint at C
    assert answer.execution == 2  # answered once the next execution started
    assert answer.state in (
        ex.OPERATION_STATE_RUNNING,
        ex.OPERATION_STATE_SUSPENDING,
        ex.OPERATION_STATE_SUSPENDED,
    )
    session.executions.clear()
    assert session.until_stop() == [  # the stream that followed execution 1: its end
        ("op", "CANCELING", f"ended for a restart from recovery_nodes {tree_id}:3"),
        ("root", "CANCELING"),
        ("C", "CANCELING"),  # held at its breakpoint
        ("C", "CANCELED"),
        ("root", "CANCELED"),
        ("op", "CANCELED"),
    ]
    assert session.executions == {1}
    session.executions.clear()
    session.follow()
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("root", "SELECTED"),
        ("root", "RUNNING"),
        ("A", "SELECTED"),
        ("A", "SUCCEEDED"),  # done before B: not run
        ("B", "SELECTED"),
        ("B", "RUNNING"),
        ("B", "SUCCEEDED"),
        ("C", "SELECTED"),
        ("op", "SUSPENDED", "C", "breakpoint BEFORE"),  # its decorator stops it again
    ]
    session.resume()
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("C", "RUNNING"),
        ("C", "SUCCEEDED"),
        ("root", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]
    assert session.executions == {2}
    result = basic_pb2.EchoResult()
    _value(cell, session, "b_result").value.Unpack(result)
    assert result.text == "B saw from A"  # B read A's result from the kept blackboard
    metadata = session.metadata()
    assert (metadata.state, metadata.execution) == (ex.OPERATION_STATE_SUCCEEDED, 2)


def test_restart_from_a_suspending_operation_is_refused_naming_the_state(cell: Cell) -> None:
    ids = Counter()
    slow = task(ids, "sleep", basic_pb2.SleepParams(seconds=30), name="slow")
    session = Session(cell, tree(seq(ids, slow, task(ids, "noop", name="after"), name="root")))
    session.start()
    session.until("slow", "RUNNING")
    cell.ops.SuspendOperation(ex.SuspendOperationRequest(name=session.name))
    assert session.until("op", "SUSPENDING")[-1] == ("op", "SUSPENDING", "", "")
    tree_id = session.metadata().behavior_tree.tree_id
    with pytest.raises(grpc.RpcError) as refused:
        session.restart((tree_id, 3), follow=False)
    assert refused.value.code() == grpc.StatusCode.FAILED_PRECONDITION
    assert "is SUSPENDING; a restart from nodes needs a FAILED, CANCELED" in str(
        refused.value.details()
    )
    assert "wait for its in-flight skill calls to end" in str(refused.value.details())
    cell.ops.CancelOperation(ex.CancelOperationRequest(name=session.name))
    assert session.until_stop()[-1] == ("op", "CANCELED")

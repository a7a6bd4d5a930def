"""Step-wise execution: STEP takes one node per resume, NEXT steps over a subtree (issue 12)."""

from __future__ import annotations

import itertools

import grpc
import pytest
from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

from tests.integration.conftest import Cell
from tests.integration.trees import Counter, seq, task, tree

from .session import Session


def test_step_through_a_five_node_sequence_takes_one_node_per_resume(cell: Cell) -> None:
    ids = Counter()
    names = [f"n{i}" for i in range(1, 6)]
    root = seq(ids, *[task(ids, "noop", name=n) for n in names], name="root")
    session = Session(cell, tree(root))
    session.start(step_wise=True)
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("root", "SELECTED"),
        ("op", "SUSPENDED", "root", "step"),
    ]
    session.resume(ex.RESUME_MODE_STEP)
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("root", "RUNNING"),
        ("n1", "SELECTED"),
        ("op", "SUSPENDED", "n1", "step"),
    ]
    for done, selected in itertools.pairwise(names):
        session.resume(ex.RESUME_MODE_STEP)
        assert session.until_stop() == [
            ("op", "RUNNING"),
            (done, "RUNNING"),
            (done, "SUCCEEDED"),
            (selected, "SELECTED"),
            ("op", "SUSPENDED", selected, "step"),
        ]
    session.resume(ex.RESUME_MODE_STEP)
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("n5", "RUNNING"),
        ("n5", "SUCCEEDED"),
        ("root", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]


def _with_subtree() -> bt.BehaviorTree:
    ids = Counter()
    inner_ids = Counter()
    inner = bt.BehaviorTree(
        name="inner",
        tree_id="stepped-over",
        root=seq(
            inner_ids,
            task(inner_ids, "noop", name="x"),
            task(inner_ids, "noop", name="y"),
            name="inner root",
        ),
    )
    return tree(
        seq(
            ids,
            task(ids, "noop", name="a"),
            bt.Node(id=ids(), name="group", sub_tree=bt.SubTreeNode(tree=inner)),
            task(ids, "noop", name="b"),
            name="root",
        )
    )


def test_next_over_a_subtree_does_not_stop_inside_it(cell: Cell) -> None:
    session = Session(cell, _with_subtree())
    session.start(step_wise=True)
    session.until_stop()  # root
    session.resume(ex.RESUME_MODE_STEP)
    assert session.until_stop()[-1] == ("op", "SUSPENDED", "a", "step")
    session.resume(ex.RESUME_MODE_STEP)
    assert session.until_stop()[-1] == ("op", "SUSPENDED", "group", "step")
    session.resume(ex.RESUME_MODE_NEXT)
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("group", "RUNNING"),
        ("inner root", "SELECTED"),
        ("inner root", "RUNNING"),
        ("x", "SELECTED"),
        ("x", "RUNNING"),
        ("x", "SUCCEEDED"),
        ("y", "SELECTED"),
        ("y", "RUNNING"),
        ("y", "SUCCEEDED"),
        ("inner root", "SUCCEEDED"),
        ("group", "SUCCEEDED"),
        ("b", "SELECTED"),
        ("op", "SUSPENDED", "b", "step"),
    ]
    session.resume(ex.RESUME_MODE_CONTINUE)  # normal mode: runs to the end
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("b", "RUNNING"),
        ("b", "SUCCEEDED"),
        ("root", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]


def test_step_on_a_running_operation_and_resume_of_a_finished_one_are_refused(
    cell: Cell,
) -> None:
    ids = Counter()
    session = Session(cell, tree(task(ids, "sleep", basic_pb2.SleepParams(seconds=5), name="z")))
    session.start()
    session.until("z", "RUNNING")
    for mode, word in ((ex.RESUME_MODE_STEP, "STEP"), (ex.RESUME_MODE_NEXT, "NEXT")):
        with pytest.raises(grpc.RpcError) as refused:
            session.resume(mode)
        assert refused.value.code() == grpc.StatusCode.FAILED_PRECONDITION
        assert f"is RUNNING; {word} needs a suspended operation" in str(refused.value.details())
    with pytest.raises(grpc.RpcError) as running:
        session.resume(ex.RESUME_MODE_CONTINUE)
    assert running.value.code() == grpc.StatusCode.FAILED_PRECONDITION
    assert "is RUNNING; only a suspended operation can be resumed" in str(running.value.details())
    with pytest.raises(grpc.RpcError) as unknown:
        session.resume(9)
    assert unknown.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "mode: unknown resume mode 9" in str(unknown.value.details())
    cell.ops.CancelOperation(ex.CancelOperationRequest(name=session.name))
    assert session.until_stop()[-1] == ("op", "CANCELED")
    with pytest.raises(grpc.RpcError) as finished:
        session.resume(ex.RESUME_MODE_CONTINUE)
    assert finished.value.code() == grpc.StatusCode.FAILED_PRECONDITION
    assert "is CANCELED; only a suspended operation can be resumed" in str(finished.value.details())
    with pytest.raises(grpc.RpcError) as suspend:
        cell.ops.SuspendOperation(ex.SuspendOperationRequest(name=session.name))
    assert suspend.value.code() == grpc.StatusCode.FAILED_PRECONDITION
    assert "is CANCELED" in str(suspend.value.details())

"""SUSPENDING: a suspension waits for the skill calls in flight, then is SUSPENDED (issue 12).

A breakpoint on one branch of a Parallel while a sibling's `sleep` skill is in flight: the
operation is SUSPENDING (naming the node and breakpoint) until that call ends, selects no new
node meanwhile, then SUSPENDED. Resume and cancel work from SUSPENDING; SuspendOperation with
a skill in flight is SUSPENDING at once. With nothing in flight a stop goes straight to
SUSPENDED (test_breakpoints.py asserts those sequences whole).
"""

from __future__ import annotations

import grpc
import pytest
from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

from tests.integration.conftest import Cell
from tests.integration.trees import Counter, seq, task, tree

from .session import Event, Session

BEFORE = bt.BREAKPOINT_TYPE_BEFORE
HIT = ("op", "SUSPENDING", "p", "breakpoint BEFORE")


def noop(ids: Counter, name: str, breakpoint: int = 0) -> bt.Node:
    node = task(ids, "noop", name=name)
    node.decorators.breakpoint = breakpoint  # type: ignore[assignment]
    return node


def parallel(seconds: float) -> bt.BehaviorTree:
    """Parallel[left: Sequence[sleep "long", "after long"], right: Sequence[p (BEFORE), q]]."""
    ids = Counter()
    left = seq(
        ids,
        task(ids, "sleep", basic_pb2.SleepParams(seconds=seconds), name="long"),
        noop(ids, "after long"),
        name="left",
    )
    right = seq(ids, noop(ids, "p", BEFORE), noop(ids, "q"), name="right")
    return tree(bt.Node(id=ids(), name="both", parallel=bt.ParallelNode(children=[left, right])))


def until_suspending(session: Session) -> list[Event]:
    """Events from the start up to the SUSPENDING event; the sleep is in flight then."""
    seen = session.until("p", "SELECTED")
    seen += session.until("op", "SUSPENDING")
    assert seen[-1] == HIT
    assert ("long", "RUNNING") in seen and ("long", "SUCCEEDED") not in seen
    return seen


def test_a_breakpoint_beside_an_in_flight_skill_is_suspending_until_the_skill_ends(
    cell: Cell,
) -> None:
    session = Session(cell, parallel(seconds=2.0))
    session.start()
    start = until_suspending(session)
    assert start[0] == ("op", "RUNNING")
    assert ("op", "SUSPENDED", "p", "breakpoint BEFORE") not in start
    assert session.metadata().state == ex.OPERATION_STATE_SUSPENDING
    # The sleep ends: its Task is terminal, then the operation is SUSPENDED; nothing new
    # is selected meanwhile ("after long" and q stay ACCEPTED, p SELECTED).
    assert session.until_stop() == [
        ("long", "SUCCEEDED"),
        ("op", "SUSPENDED", "p", "breakpoint BEFORE"),
    ]
    assert session.metadata().state == ex.OPERATION_STATE_SUSPENDED
    states = session.states()
    assert states["after long"] == bt.NODE_STATE_ACCEPTED
    assert states["p"] == bt.NODE_STATE_SELECTED
    assert states["q"] == bt.NODE_STATE_ACCEPTED
    session.resume()
    rest = session.until_stop()
    assert rest[0] == ("op", "RUNNING")
    assert rest[-2:] == [("both", "SUCCEEDED"), ("op", "SUCCEEDED")]
    assert [e for e in rest if e[0] == "op"] == [("op", "RUNNING"), ("op", "SUCCEEDED")]
    for name in ("p", "after long", "q"):
        assert rest.index((name, "RUNNING")) < rest.index((name, "SUCCEEDED"))


def test_cancel_while_suspending_ends_canceled(cell: Cell) -> None:
    session = Session(cell, parallel(seconds=30.0))
    session.start()
    until_suspending(session)
    cell.ops.CancelOperation(ex.CancelOperationRequest(name=session.name))
    rest = session.until_stop()
    assert rest[0] == ("op", "CANCELING")
    assert rest.index(("long", "CANCELING")) < rest.index(("long", "CANCELED"))
    assert rest[-1] == ("op", "CANCELED")
    assert ("op", "SUSPENDED", "p", "breakpoint BEFORE") not in rest
    assert ("after long", "SELECTED") not in rest and ("q", "SELECTED") not in rest


def test_resume_while_suspending_goes_straight_back_to_running(cell: Cell) -> None:
    session = Session(cell, parallel(seconds=1.0))
    session.start()
    until_suspending(session)
    with pytest.raises(grpc.RpcError) as step:
        session.resume(ex.RESUME_MODE_STEP)
    assert step.value.code() == grpc.StatusCode.FAILED_PRECONDITION
    assert "SUSPENDING" in str(step.value.details())
    with pytest.raises(grpc.RpcError) as again:
        cell.ops.SuspendOperation(ex.SuspendOperationRequest(name=session.name))
    assert again.value.code() == grpc.StatusCode.FAILED_PRECONDITION
    assert "SUSPENDING" in str(again.value.details())
    session.resume()
    rest = session.until_stop()
    assert rest[0] == ("op", "RUNNING")
    assert [e for e in rest if e[0] == "op"] == [("op", "RUNNING"), ("op", "SUCCEEDED")]
    assert rest.index(("p", "RUNNING")) < rest.index(("p", "SUCCEEDED"))
    assert rest.index(("long", "SUCCEEDED")) < rest.index(("after long", "SELECTED"))


def test_suspend_operation_with_a_skill_in_flight_is_suspending_at_once(cell: Cell) -> None:
    ids = Counter()
    root = seq(
        ids,
        task(ids, "sleep", basic_pb2.SleepParams(seconds=1.0), name="long"),
        noop(ids, "next"),
        name="root",
    )
    session = Session(cell, tree(root))
    session.start()
    session.until("long", "RUNNING")
    cell.ops.SuspendOperation(ex.SuspendOperationRequest(name=session.name))
    assert session.until_stop() == [
        ("op", "SUSPENDING", "", ""),
        ("long", "SUCCEEDED"),
        ("op", "SUSPENDED", "", ""),
    ]
    assert session.states()["next"] == bt.NODE_STATE_ACCEPTED
    session.resume()
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("next", "SELECTED"),
        ("next", "RUNNING"),
        ("next", "SUCCEEDED"),
        ("root", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]

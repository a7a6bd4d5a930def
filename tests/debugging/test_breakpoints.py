"""Breakpoints against real processes, each with its whole event sequence (issue 12)."""

from __future__ import annotations

import grpc
import pytest
from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

from tests.integration.conftest import Cell
from tests.integration.trees import Counter, seq, task, tree

from .session import Session

BEFORE = bt.BREAKPOINT_TYPE_BEFORE
AFTER = bt.BREAKPOINT_TYPE_AFTER


def noop(ids: Counter, name: str, breakpoint: int = 0) -> bt.Node:
    node = task(ids, "noop", name=name)
    if breakpoint:
        node.decorators.breakpoint = breakpoint  # type: ignore[assignment]
    return node


def three(breakpoint: int) -> bt.BehaviorTree:
    ids = Counter()
    return tree(
        seq(
            ids,
            noop(ids, "a"),
            noop(ids, "b", breakpoint),
            noop(ids, "c"),
            name="root",
        )
    )


def test_before_stops_after_selected_and_resume_runs_it(cell: Cell) -> None:
    session = Session(cell, three(BEFORE))
    session.start()
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("root", "SELECTED"),
        ("root", "RUNNING"),
        ("a", "SELECTED"),
        ("a", "RUNNING"),
        ("a", "SUCCEEDED"),
        ("b", "SELECTED"),
        ("op", "SUSPENDED", "b", "breakpoint BEFORE"),
    ]
    states = {n.name: n.state for n in _nodes(session.metadata().behavior_tree)}
    assert states["b"] == bt.NODE_STATE_SELECTED and states["c"] == bt.NODE_STATE_ACCEPTED
    session.resume()
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("b", "RUNNING"),
        ("b", "SUCCEEDED"),
        ("c", "SELECTED"),
        ("c", "RUNNING"),
        ("c", "SUCCEEDED"),
        ("root", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]


def test_after_stops_once_terminal_before_the_next_sibling(cell: Cell) -> None:
    session = Session(cell, three(AFTER))
    session.start()
    assert session.until_stop()[-4:] == [
        ("b", "SELECTED"),
        ("b", "RUNNING"),
        ("b", "SUCCEEDED"),
        ("op", "SUSPENDED", "b", "breakpoint AFTER"),
    ]
    states = {n.name: n.state for n in _nodes(session.metadata().behavior_tree)}
    assert states["c"] == bt.NODE_STATE_ACCEPTED  # not SELECTED
    session.resume()
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("c", "SELECTED"),
        ("c", "RUNNING"),
        ("c", "SUCCEEDED"),
        ("root", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]


def _slow_tree() -> bt.BehaviorTree:
    """[nap (0.4 s), b, c]: time to add or delete a breakpoint while nap runs."""
    ids = Counter()
    return tree(
        seq(
            ids,
            task(ids, "sleep", basic_pb2.SleepParams(seconds=0.4), name="nap"),
            noop(ids, "b"),
            noop(ids, "c"),
            name="root",
        )
    )


def _until_running(session: Session, name: str) -> None:
    assert session._stream is not None
    for event in session._stream:
        if event.node_name == name and event.new_state == bt.NODE_STATE_RUNNING:
            return
    raise AssertionError(f"{name} never ran")


def test_a_run_time_breakpoint_added_while_running_is_hit(cell: Cell) -> None:
    session = Session(cell, _slow_tree())
    session.start()
    _until_running(session, "nap")
    tree_id = session.metadata().behavior_tree.tree_id
    session.add_breakpoint(tree_id, 3, BEFORE)  # c
    listed = cell.ops.ListBreakpoints(ex.ListBreakpointsRequest(name=session.name))
    assert [(p.node_id, p.type) for p in listed.breakpoints] == [(3, BEFORE)]
    assert session.until_stop() == [
        ("nap", "SUCCEEDED"),
        ("b", "SELECTED"),
        ("b", "RUNNING"),
        ("b", "SUCCEEDED"),
        ("c", "SELECTED"),
        ("op", "SUSPENDED", "c", "breakpoint BEFORE"),
    ]
    session.resume()
    assert session.until_stop()[-1] == ("op", "SUCCEEDED")


def test_a_breakpoint_deleted_before_it_is_reached_lets_the_tree_run_through(
    cell: Cell,
) -> None:
    session = Session(cell, _slow_tree())
    session.start()
    _until_running(session, "nap")
    tree_id = session.metadata().behavior_tree.tree_id
    session.add_breakpoint(tree_id, 3, BEFORE)
    point = bt.Breakpoint(tree_id=tree_id, node_id=3, type=BEFORE)
    cell.ops.DeleteBreakpoint(ex.DeleteBreakpointRequest(name=session.name, breakpoint=point))
    events = session.until_stop()
    assert events[-1] == ("op", "SUCCEEDED")
    assert not [e for e in events if e[0] == "op" and e[1] == "SUSPENDED"]


def test_cancel_while_suspended_at_a_breakpoint_ends_canceled(cell: Cell) -> None:
    session = Session(cell, three(BEFORE))
    session.start()
    assert session.until_stop()[-1] == ("op", "SUSPENDED", "b", "breakpoint BEFORE")
    with pytest.raises(grpc.RpcError) as again:  # suspend in a wrong state names it
        cell.ops.SuspendOperation(ex.SuspendOperationRequest(name=session.name))
    assert again.value.code() == grpc.StatusCode.FAILED_PRECONDITION
    assert "is SUSPENDED; only a running operation can be suspended" in str(again.value.details())
    cell.ops.CancelOperation(ex.CancelOperationRequest(name=session.name))
    assert session.until_stop() == [
        ("op", "CANCELING"),
        ("root", "CANCELING"),  # RUNNING nodes are marked first (CancelOperation)
        ("b", "CANCELING"),  # SELECTED, held at its breakpoint
        ("b", "CANCELED"),
        ("root", "CANCELED"),
        ("op", "CANCELED"),
    ]


def test_bad_breakpoints_are_refused_naming_what_is_wrong(cell: Cell) -> None:
    session = Session(cell, three(0))
    tree_id = session.metadata().behavior_tree.tree_id
    with pytest.raises(grpc.RpcError) as missing:
        session.add_breakpoint(tree_id, 99, BEFORE)
    assert missing.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert f"no node 99 in tree '{tree_id}'" in str(missing.value.details())
    with pytest.raises(grpc.RpcError) as untyped:
        session.add_breakpoint(tree_id, 2, 0)
    assert untyped.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "breakpoint.type" in str(untyped.value.details())
    with pytest.raises(grpc.RpcError) as absent:
        point = bt.Breakpoint(tree_id=tree_id, node_id=2, type=AFTER)
        cell.ops.DeleteBreakpoint(ex.DeleteBreakpointRequest(name=session.name, breakpoint=point))
    assert absent.value.code() == grpc.StatusCode.NOT_FOUND
    bad = three(BEFORE)
    bad.root.sequence.children[0].decorators.breakpoint = 7  # type: ignore[assignment]
    with pytest.raises(grpc.RpcError) as unknown:
        cell.ops.CreateOperation(ex.CreateOperationRequest(behavior_tree=bad))
    assert unknown.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert "decorators.breakpoint: unknown type 7" in str(unknown.value.details())


def _nodes(behavior_tree: bt.BehaviorTree) -> list[bt.Node]:
    found: list[bt.Node] = []
    stack = [behavior_tree.root]
    while stack:
        node = stack.pop()
        found.append(node)
        stack.extend(node.sequence.children)
        stack.extend(node.parallel.children)
        if node.HasField("sub_tree"):
            stack.append(node.sub_tree.tree.root)
        if node.HasField("loop"):
            stack.append(node.loop.do)
        if node.HasField("retry"):
            stack.extend([node.retry.child, node.retry.recovery])
    return found

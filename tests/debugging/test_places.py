"""Breakpoints inside a Parallel, a Retry's recovery, a Loop body and a SubTree (issue 12)."""

from __future__ import annotations

from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt

from tests.integration.conftest import Cell
from tests.integration.trees import Counter, seq, task, tree

from .session import Session

BEFORE = bt.BREAKPOINT_TYPE_BEFORE


def noop(ids: Counter, name: str, breakpoint: int = 0) -> bt.Node:
    node = task(ids, "noop", name=name)
    node.decorators.breakpoint = breakpoint  # type: ignore[assignment]
    return node


def test_parallel_siblings_finish_in_flight_skills_but_select_nothing_new(cell: Cell) -> None:
    ids = Counter()
    left = seq(
        ids,
        task(ids, "sleep", basic_pb2.SleepParams(seconds=0.5), name="long"),
        noop(ids, "after long"),
        name="left",
    )
    right = seq(ids, noop(ids, "p", BEFORE), noop(ids, "q"), name="right")
    root = bt.Node(id=ids(), name="both", parallel=bt.ParallelNode(children=[left, right]))
    session = Session(cell, tree(root))
    session.start()
    stop = session.until_stop()
    # SUSPENDING while the in-flight skill ends (test_suspending.py has the details); its
    # Sequence selects nothing new.
    assert stop[-3:] == [
        ("op", "SUSPENDING", "p", "breakpoint BEFORE"),
        ("long", "SUCCEEDED"),
        ("op", "SUSPENDED", "p", "breakpoint BEFORE"),
    ]
    states = session.states()
    assert states["after long"] == bt.NODE_STATE_ACCEPTED
    assert states["p"] == bt.NODE_STATE_SELECTED
    assert states["q"] == bt.NODE_STATE_ACCEPTED
    session.resume()
    rest = session.until_stop()
    assert rest[0] == ("op", "RUNNING")
    assert rest[-2:] == [("both", "SUCCEEDED"), ("op", "SUCCEEDED")]
    assert rest.index(("p", "RUNNING")) < rest.index(("p", "SUCCEEDED"))
    for name in ("after long", "q"):
        assert rest.index((name, "SELECTED")) < rest.index((name, "SUCCEEDED"))


def test_a_breakpoint_in_a_retry_recovery_stops_between_tries(cell: Cell) -> None:
    ids = Counter()
    flaky = task(ids, "fail_n_times", basic_pb2.FailNTimesParams(n=1, tag="recovery-bp"))
    flaky.name = "flaky"
    retry = bt.Node(
        id=ids(),
        name="retry",
        retry=bt.RetryNode(child=flaky, max_tries=3, recovery=noop(ids, "recover", BEFORE)),
    )
    session = Session(cell, tree(retry))
    session.start()
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("retry", "SELECTED"),
        ("retry", "RUNNING"),
        ("flaky", "SELECTED"),
        ("flaky", "RUNNING"),
        ("flaky", "FAILED"),
        ("recover", "SELECTED"),
        ("op", "SUSPENDED", "recover", "breakpoint BEFORE"),
    ]
    session.resume()
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("recover", "RUNNING"),
        ("recover", "SUCCEEDED"),
        ("flaky", "SELECTED"),
        ("flaky", "RUNNING"),
        ("flaky", "SUCCEEDED"),
        ("retry", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]


def test_a_breakpoint_in_a_loop_body_is_hit_on_every_iteration(cell: Cell) -> None:
    ids = Counter()
    loop = bt.Node(
        id=ids(), name="loop", loop=bt.LoopNode(do=noop(ids, "body", BEFORE), max_times=3)
    )
    session = Session(cell, tree(loop))
    session.start()
    first = session.until_stop()
    assert first[-2:] == [("body", "SELECTED"), ("op", "SUSPENDED", "body", "breakpoint BEFORE")]
    for _ in range(2):
        session.resume()
        assert session.until_stop() == [
            ("op", "RUNNING"),
            ("body", "RUNNING"),
            ("body", "SUCCEEDED"),
            ("body", "SELECTED"),
            ("op", "SUSPENDED", "body", "breakpoint BEFORE"),
        ]
    session.resume()
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("body", "RUNNING"),
        ("body", "SUCCEEDED"),
        ("loop", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]


def test_a_run_time_breakpoint_inside_a_subtree(cell: Cell) -> None:
    ids = Counter()
    inner_ids = Counter()
    inner = bt.BehaviorTree(
        name="inner",
        tree_id="inner-tree",
        root=seq(inner_ids, noop(inner_ids, "x"), noop(inner_ids, "y"), name="inner root"),
    )
    root = seq(
        ids,
        noop(ids, "a"),
        bt.Node(id=ids(), name="group", sub_tree=bt.SubTreeNode(tree=inner)),
        name="root",
    )
    session = Session(cell, tree(root))
    session.add_breakpoint("inner-tree", 2, BEFORE)  # y: the subtree's own id space
    session.start()
    assert session.until_stop() == [
        ("op", "RUNNING"),
        ("root", "SELECTED"),
        ("root", "RUNNING"),
        ("a", "SELECTED"),
        ("a", "RUNNING"),
        ("a", "SUCCEEDED"),
        ("group", "SELECTED"),
        ("group", "RUNNING"),
        ("inner root", "SELECTED"),
        ("inner root", "RUNNING"),
        ("x", "SELECTED"),
        ("x", "RUNNING"),
        ("x", "SUCCEEDED"),
        ("y", "SELECTED"),
        ("op", "SUSPENDED", "y", "breakpoint BEFORE"),
    ]
    session.resume()
    assert session.until_stop()[-1] == ("op", "SUCCEEDED")

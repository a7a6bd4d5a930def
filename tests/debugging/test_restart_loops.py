"""Restart from a node inside a Loop (recovery_nodes): the iteration that was running runs
again, with its own counter (and, for a for-each Loop, its own item); the earlier ones do not
(issue 12). Each Loop's body appends what it saw to `visited`, so the blackboard kept across
the executions tells which iterations ran, in which order."""

from __future__ import annotations

from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import blackboard_pb2 as bb
from btexec.v1 import executive_pb2 as ex
from google.protobuf import json_format, struct_pb2

from tests.integration.conftest import Cell
from tests.integration.trees import Counter, cel, seq, task, tree

from .session import Session


def data(ids: Counter, name: str, key: str, expression: str) -> bt.Node:
    write = bt.DataNode.CreateOrUpdate(blackboard_key=key, cel_expression=expression)
    return bt.Node(id=ids(), name=name, data=bt.DataNode(create_or_update=write))


def visited(cell: Cell, session: Session) -> list[object]:
    value = cell.board.GetValue(bb.GetValueRequest(operation=session.name, key="visited"))
    items = struct_pb2.ListValue()
    value.value.Unpack(items)
    return list(json_format.MessageToDict(items))


def loop_failure(session: Session) -> str:
    """The failure message of the node named 'loop', as GetOperation tells it."""
    stack = [session.metadata().behavior_tree.root]
    while stack:
        node = stack.pop()
        if node.name == "loop":
            return node.failure_message
        stack.extend(node.sequence.children)
    raise AssertionError("no node 'loop'")


ITERATION = [
    ("body", "SELECTED"),
    ("body", "RUNNING"),
    ("step", "SELECTED"),
    ("step", "RUNNING"),
    ("step", "SUCCEEDED"),
    ("visit", "SELECTED"),
    ("visit", "RUNNING"),
    ("visit", "SUCCEEDED"),
    ("body", "SUCCEEDED"),
]
FAILED_STEP = [
    ("body", "SELECTED"),
    ("body", "RUNNING"),
    ("step", "SELECTED"),
    ("step", "RUNNING"),
    ("step", "FAILED"),
    ("body", "FAILED"),
    ("loop", "FAILED"),
    ("root", "FAILED"),
    ("op", "FAILED"),
]
RESTARTED = [
    ("op", "RUNNING"),
    ("root", "SELECTED"),
    ("root", "RUNNING"),
    ("init", "SELECTED"),
    ("init", "SUCCEEDED"),  # counted as done: before the restart node
    ("loop", "SELECTED"),
    ("loop", "RUNNING"),
]


def in_a_tree(ids: Counter, loop: bt.Node, *init: bt.Node) -> bt.BehaviorTree:
    return tree(seq(ids, *init, loop, name="root"))


def test_restart_in_the_second_iteration_of_a_for_each_reruns_its_item_only(cell: Cell) -> None:
    """Item "b" fails twice: restarted twice from the failing Task, each restart runs "b"
    again (the second one from an execution that was itself a restart), never "a"."""
    ids = Counter()
    step = task(
        ids,
        "fail_n_times",
        assign={"tag": '"restart-each-" + item', "n": 'item == "b" ? 2 : 0'},
        name="step",
    )
    body = seq(ids, step, data(ids, "visit", "visited", "visited + [item]"), name="body")
    each = bt.LoopNode(do=body, loop_counter_key="i")
    each.for_each.generator_cel_expression = '["a", "b", "c"]'
    each.for_each.value_blackboard_key = "item"
    loop = bt.Node(id=ids(), name="loop", loop=each)
    session = Session(cell, in_a_tree(ids, loop, data(ids, "init", "visited", "[]")))
    session.start()
    first = session.until_stop()
    assert first[-len(FAILED_STEP) :] == FAILED_STEP
    assert visited(cell, session) == ["a"]
    assert loop_failure(session).startswith("item 1:")
    tree_id = session.metadata().behavior_tree.tree_id

    session.restart((tree_id, step.id))
    assert session.until_stop() == RESTARTED + FAILED_STEP  # "b" again, its second call
    assert loop_failure(session).startswith("item 1:")
    assert visited(cell, session) == ["a"]

    session.restart((tree_id, step.id))  # from an execution that was a restart itself
    assert session.until_stop() == [
        *RESTARTED,
        *ITERATION,  # "b", its third call succeeds
        *ITERATION,  # "c"
        ("loop", "SUCCEEDED"),
        ("root", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]
    assert visited(cell, session) == ["a", "b", "c"]
    assert session.metadata().execution == 3


def fails_in_iteration_1_then_restarts_twice(
    cell: Cell, ids: Counter, loop: bt.Node, step: bt.Node
) -> None:
    """The Loop (0, 1, 2) runs with its step failing twice in iteration 1: a restart at the
    step reruns iteration 1 (it fails again), a second one runs iterations 1 and 2 to the end;
    iteration 0 is never run again."""
    session = Session(cell, in_a_tree(ids, loop, data(ids, "init", "visited", "[]")))
    session.start()
    assert session.until_stop()[-len(FAILED_STEP) :] == FAILED_STEP
    assert loop_failure(session).startswith("iteration 1:")
    tree_id = session.metadata().behavior_tree.tree_id

    session.restart((tree_id, step.id))
    assert session.until_stop() == RESTARTED + FAILED_STEP
    assert loop_failure(session).startswith("iteration 1:")

    session.restart((tree_id, step.id))
    assert session.until_stop() == [
        *RESTARTED,
        *ITERATION,  # 1
        *ITERATION,  # 2
        ("loop", "SUCCEEDED"),
        ("root", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]
    assert visited(cell, session) == [0, 1, 2]


def test_restart_in_the_second_iteration_of_a_while_loop_reruns_that_iteration(
    cell: Cell,
) -> None:
    """A Loop with a counter key and a `while` over it: the restarted iteration is 1 for
    the condition, the body and the failure message alike, twice in a row."""
    ids = Counter()
    step = task(
        ids,
        "fail_n_times",
        assign={"tag": '"restart-while-" + string(i)', "n": "i == 1 ? 2 : 0"},
        name="step",
    )
    body = seq(ids, step, data(ids, "visit", "visited", "visited + [i]"), name="body")
    counted = bt.LoopNode(do=body, loop_counter_key="i")
    getattr(counted, "while").CopyFrom(cel("i < 3"))
    loop = bt.Node(id=ids(), name="loop", loop=counted)
    fails_in_iteration_1_then_restarts_twice(cell, ids, loop, step)


def test_restart_in_a_loop_without_a_counter_key_runs_only_the_iterations_left(
    cell: Cell,
) -> None:
    """max_times 3 and no counter key (the count is the Loop's own): a restart in its
    second iteration runs two iterations, not three; twice in a row."""
    ids = Counter()
    step = task(
        ids,
        "fail_n_times",
        assign={
            "tag": '"restart-unkeyed-" + string(size(visited))',
            "n": "size(visited) == 1 ? 2 : 0",
        },
        name="step",
    )
    body = seq(ids, step, data(ids, "visit", "visited", "visited + [size(visited)]"), name="body")
    loop = bt.Node(id=ids(), name="loop", loop=bt.LoopNode(do=body, max_times=3))
    fails_in_iteration_1_then_restarts_twice(cell, ids, loop, step)


def test_restart_late_in_a_long_loop_counts_iterations_the_memory_no_longer_holds(
    cell: Cell,
) -> None:
    """A finished operation keeps only its last events in memory (the record has them
    all): a Loop without a counter key restarted in iteration 20 of 30 runs 20 to 29, its
    count read from the whole execution, not from the events memory still holds."""
    ids = Counter()
    step = task(
        ids,
        "fail_n_times",
        assign={
            "tag": '"restart-long-" + string(size(visited))',
            "n": "size(visited) == 20 ? 1 : 0",
        },
        name="step",
    )
    body = seq(ids, step, data(ids, "visit", "visited", "visited + [size(visited)]"), name="body")
    loop = bt.Node(id=ids(), name="loop", loop=bt.LoopNode(do=body, max_times=30))
    session = Session(cell, in_a_tree(ids, loop, data(ids, "init", "visited", "[]")))
    session.start()
    first = session.until_stop()
    assert first[-len(FAILED_STEP) :] == FAILED_STEP
    assert first.count(("step", "RUNNING")) == 21
    assert loop_failure(session).startswith("iteration 20:")
    tree_id = session.metadata().behavior_tree.tree_id

    session.restart((tree_id, step.id))
    events = session.until_stop()
    assert events[: len(RESTARTED)] == RESTARTED
    assert events[len(RESTARTED) :] == [
        *ITERATION * 10,
        ("loop", "SUCCEEDED"),
        ("root", "SUCCEEDED"),
        ("op", "SUCCEEDED"),
    ]
    assert visited(cell, session) == list(range(30))


def test_restart_from_a_breakpoint_in_the_second_item_of_a_for_each_reruns_that_item(
    cell: Cell,
) -> None:
    """SUSPENDED before the body's Task with item "b": the restart ends that execution and
    runs "b" again, then "c"; "a" is not repeated."""
    ids = Counter()
    step = task(ids, "noop", name="step")
    body = seq(ids, step, data(ids, "visit", "visited", "visited + [item]"), name="body")
    each = bt.LoopNode(do=body, loop_counter_key="i")
    each.for_each.generator_cel_expression = '["a", "b", "c"]'
    each.for_each.value_blackboard_key = "item"
    loop = bt.Node(id=ids(), name="loop", loop=each)
    session = Session(cell, in_a_tree(ids, loop, data(ids, "init", "visited", "[]")))
    tree_id = session.metadata().behavior_tree.tree_id
    session.add_breakpoint(tree_id, step.id, bt.BREAKPOINT_TYPE_BEFORE)
    session.start()
    assert session.until_stop()[-1] == ("op", "SUSPENDED", "step", "breakpoint BEFORE")  # a
    session.resume()
    assert session.until_stop()[-1] == ("op", "SUSPENDED", "step", "breakpoint BEFORE")  # b
    assert visited(cell, session) == ["a"]
    session.restart((tree_id, step.id))
    assert session.until_stop() == [
        *RESTARTED,
        ("body", "SELECTED"),
        ("body", "RUNNING"),
        ("step", "SELECTED"),
        ("op", "SUSPENDED", "step", "breakpoint BEFORE"),  # b again
    ]
    cell.ops.DeleteAllBreakpoints(ex.DeleteAllBreakpointsRequest(name=session.name))
    session.resume()
    events = session.until_stop()
    assert events[-1] == ("op", "SUCCEEDED")
    assert events.count(("step", "RUNNING")) == 2  # b, then c
    assert visited(cell, session) == ["a", "b", "c"]

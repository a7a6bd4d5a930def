"""The terminal views of a WAITING Task (no processes: the views are plain functions of
events): `btexec events` prints what it waits for, the live tree of `btexec run` shows it
until the Task runs."""

from __future__ import annotations

from btexec.client.cli._view import LiveTree
from btexec.client.progress import event_line
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2
from rich.console import Console

S = bt.NodeState
WHY = "waiting for arm 'panda' (slot arm) held by operations/a tree 'root' node 2 'first'"


def tree() -> bt.BehaviorTree:
    call = bt.BehaviorCall(skill_id="move_joints")
    root = bt.Node(id=1, name="both", parallel=bt.ParallelNode())
    root.parallel.children.add(id=2, name="first", task=bt.TaskNode(call_behavior=call))
    root.parallel.children.add(id=3, name="second", task=bt.TaskNode(call_behavior=call))
    return bt.BehaviorTree(tree_id="root", root=root)


def event(
    node: int,
    name: str,
    old: bt.NodeState.ValueType,
    new: bt.NodeState.ValueType,
    message: str = "",
) -> executive_pb2.NodeStateEvent:
    return executive_pb2.NodeStateEvent(
        sequence=node * 10 + new,
        tree_id="root",
        node_id=node,
        node_name=name,
        old_state=old,
        new_state=new,
        failure_message=message,
    )


def shown(live: LiveTree) -> str:
    console = Console(record=True, width=200)
    console.print(live.render())
    return console.export_text()


def test_the_event_line_names_what_it_waits_for() -> None:
    line = event_line(event(3, "second", S.NODE_STATE_RUNNING, S.NODE_STATE_WAITING, WHY), "root")
    assert line.endswith(f"node #3 'second' RUNNING -> WAITING ({WHY})")
    assert "UNSPECIFIED" not in line


def test_the_live_tree_shows_the_wait_until_the_task_runs() -> None:
    live = LiveTree(tree(), "operations/b")
    live.apply(event(3, "second", S.NODE_STATE_ACCEPTED, S.NODE_STATE_RUNNING))
    live.apply(event(3, "second", S.NODE_STATE_RUNNING, S.NODE_STATE_WAITING, WHY))
    (row,) = [text for text in shown(live).splitlines() if "second" in text]
    assert "⧗ second" in row and "WAITING" in row and WHY in row
    live.apply(event(3, "second", S.NODE_STATE_WAITING, S.NODE_STATE_RUNNING))
    (row,) = [text for text in shown(live).splitlines() if "second" in text]
    assert "RUNNING" in row and WHY not in row

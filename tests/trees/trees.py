"""Trees the tests register: built with the client, on the basic skill server's skills."""

from __future__ import annotations

from typing import Any

from btexec.client import BT
from btexec.client.trees import PARAMS
from btexec.v1 import behavior_tree_pb2 as bt_pb2

GREET_PARAMETERS = {"name": "string", "times": "int64"}
GREET_RESULTS = {"text": "string", "number": "double", "seen": "string"}
# `seen` is read back from the call's scope after a sleep: a call whose `said` another call
# overwrote meanwhile would return the other's text.
GREET_RETURN = "{'text': said.text, 'number': said.number, 'seen': seen}"


def greet_tree(skills: Any) -> BT.BehaviorTree:
    """echo(name, times) -> said; sleep; seen <- said.text."""
    return BT.BehaviorTree(
        "greet",
        BT.Sequence(
            [
                BT.Task(
                    skills.echo(
                        text=PARAMS.name,
                        number=BT.CelExpression(f"double({PARAMS.times})"),
                        return_value_key="said",
                    ),
                    name="say",
                ),
                BT.Task(skills.sleep(seconds=0.05), name="pause"),
                BT.Data(blackboard_key="seen", cel_expression="said.text", name="note"),
            ],
            name="greet",
        ),
        tree_id="greet",
    )


def register_greet(solution: Any) -> Any:
    """Register greet and return its class in the reloaded catalog (skills.greet)."""
    return solution.register_tree(
        greet_tree(solution.skills),
        parameters=GREET_PARAMETERS,
        results=GREET_RESULTS,
        return_value=GREET_RETURN,
        description="Echo a name, pause, and return what was said.",
    )


def task_calling(
    skill_id: str, node_id: int, label: str = "", /, **assignments: str
) -> bt_pb2.Node:
    """A Task node `label` calling skill_id with CEL assignments (parameter path -> CEL)."""
    node = bt_pb2.Node(id=node_id, name=label)
    call = node.task.call_behavior
    call.skill_id = skill_id
    for path, cel in assignments.items():
        call.assignments.add(parameter_path=path, cel_expression=cel)
    return node


def tree_of(*children: bt_pb2.Node, tree_id: str = "") -> bt_pb2.BehaviorTree:
    tree = bt_pb2.BehaviorTree(name="calls", tree_id=tree_id)
    tree.root.id = 100
    tree.root.name = "calls"
    tree.root.sequence.children.extend(children)
    return tree

"""Trees as btexec.v1 messages, built by hand: these tests speak the wire API."""

from __future__ import annotations

from typing import Any

from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from google.protobuf.message import Message


class Counter:
    def __init__(self) -> None:
        self.value = 0

    def __call__(self) -> int:
        self.value += 1
        return self.value


def task(
    ids: Counter,
    skill: str,
    params: Message | None = None,
    key: str = "",
    assign: dict[str, str] | None = None,
    name: str = "",
    timeout: float | None = None,
    node_id: int | None = None,
) -> bt.Node:
    call = bt.BehaviorCall(skill_id=skill, return_value_name=key)
    if params is not None:
        call.parameters.Pack(params)
    for path, cel in (assign or {}).items():
        call.assignments.add(parameter_path=path, cel_expression=cel)
    if timeout is not None:
        call.timeout.FromMilliseconds(int(timeout * 1000))
    return bt.Node(id=node_id or ids(), name=name or skill, task=bt.TaskNode(call_behavior=call))


def seq(ids: Counter, *children: bt.Node, **kw: Any) -> bt.Node:
    return bt.Node(
        id=kw.pop("node_id", None) or ids(), sequence=bt.SequenceNode(children=children), **kw
    )


def cel(text: str) -> bt.Condition:
    return bt.Condition(blackboard=bt.BlackboardExpression(cel_expression=text))


def tree(root: bt.Node) -> bt.BehaviorTree:
    return bt.BehaviorTree(name="test", root=root)


def echo(text: str = "", number: float = 0.0) -> basic_pb2.EchoParams:
    return basic_pb2.EchoParams(text=text, number=number)

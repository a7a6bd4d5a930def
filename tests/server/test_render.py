"""A tree's rendered node states (GetOperation, a finished operation's row) say each node's
current state, reason and message: a node that failed in one render and not in the next
has its failure cleared, and a tree sent back with output-only fields set starts clean."""

from __future__ import annotations

import random

import pytest
from btexec.server.compiler import compile_tree
from btexec.v1 import behavior_tree_pb2 as bt
from google.protobuf import any_pb2, wrappers_pb2

from tests.server.scripted import ScriptedSkills, resolve

STATES = [bt.NODE_STATE_ACCEPTED, bt.NODE_STATE_SUCCEEDED, bt.NODE_STATE_RUNNING]
REASONS = [bt.FAILURE_REASON_FAIL_NODE, bt.FAILURE_REASON_CHILD_FAILED]


def _tree(size: int, sent_back: bool) -> bt.BehaviorTree:
    value = any_pb2.Any()
    value.Pack(wrappers_pb2.Int64Value(value=1))
    children = []
    for index in range(2, size + 1):
        write = bt.DataNode.CreateOrUpdate(blackboard_key=f"k{index}", proto=value)
        child = bt.Node(id=index, data=bt.DataNode(create_or_update=write))
        if sent_back:  # as a client might send a tree it read from GetOperation
            child.state = bt.NODE_STATE_FAILED
            child.failure_reason = bt.FAILURE_REASON_FAIL_NODE
            child.failure_message = "from an earlier run"
        children.append(child)
    root = bt.Node(id=1, sequence=bt.SequenceNode(children=children))
    return bt.BehaviorTree(name="render", root=root)


@pytest.mark.parametrize("sent_back", [False, True])
def test_each_render_shows_exactly_the_current_states(sent_back: bool) -> None:
    compiled = compile_tree(_tree(30, sent_back), ScriptedSkills(), resolve)
    chance = random.Random(3)
    for _ in range(6):
        for runtime in compiled.runtimes:
            if chance.random() < 0.3:
                runtime.state = bt.NODE_STATE_FAILED
                runtime.failure_reason = chance.choice(REASONS)
                runtime.failure_message = f"failed {chance.random():.3f}"
            else:
                runtime.reset()
                runtime.state = chance.choice(STATES)
        rendered = bt.BehaviorTree.FromString(compiled.render().SerializeToString())
        runtimes = {runtime.node_id: runtime for runtime in compiled.runtimes}
        nodes = [rendered.root, *rendered.root.sequence.children]
        assert len(nodes) == len(runtimes)
        for node in nodes:
            runtime = runtimes[node.id]
            assert (node.state, node.failure_reason, node.failure_message) == (
                runtime.state,
                runtime.failure_reason,
                runtime.failure_message,
            ), runtime.label()

"""Flaws injected into a valid random tree: each must make CreateOperation INVALID_ARGUMENT.

`inject(rng, tree)` changes the tree in place and returns (what it did, the expectation):
"invalid" for every flaw here except the few that sit at the edge of what issue 8 is
deciding ("either": a Duration with out-of-range nanos, a timeout of 9e9 s or past the
Duration range).
"""

from __future__ import annotations

import random
from collections.abc import Callable

from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from google.protobuf import any_pb2

from tests.fuzz.cel_grammar import CelGrammar
from tests.fuzz.trees import MAX_DEPTH_FLAG, MAX_NODES_FLAG, packed, walk

Flaw = Callable[[random.Random, bt.BehaviorTree], str | None]
"""Changes the tree and says how, or returns None when the tree has nothing to change."""


def _nodes(tree: bt.BehaviorTree, kind: str | None = None) -> list[bt.Node]:
    return [n for n, _ in walk(tree) if kind is None or n.WhichOneof("kind") == kind]


def _any_node(rng: random.Random, tree: bt.BehaviorTree) -> bt.Node:
    return rng.choice(_nodes(tree))


def _zero_id(rng: random.Random, tree: bt.BehaviorTree) -> str:
    _any_node(rng, tree).id = 0
    return "a node id of 0"


def _duplicate_id(rng: random.Random, tree: bt.BehaviorTree) -> str | None:
    spaces: dict[int, list[bt.Node]] = {}
    owners: dict[int, bt.BehaviorTree] = {}
    for node, owner in walk(tree):
        spaces.setdefault(id(owner), []).append(node)
        owners[id(owner)] = owner
    crowded = [nodes for nodes in spaces.values() if len(nodes) > 1]
    if not crowded:
        return None
    first, second = rng.sample(rng.choice(crowded), 2)
    second.id = first.id
    return f"duplicate node id {first.id}"


def _no_kind(rng: random.Random, tree: bt.BehaviorTree) -> str:
    node = _any_node(rng, tree)
    kind = node.WhichOneof("kind")
    assert kind is not None
    node.ClearField(kind)
    return f"node {node.id} without a kind"


def _task_flaw(rng: random.Random, tree: bt.BehaviorTree) -> str | None:
    tasks = _nodes(tree, "task")
    if not tasks:
        return None
    node = rng.choice(tasks)
    call = node.task.call_behavior
    what = rng.choice(
        ("unknown", "empty", "type", "bytes", "path", "cel", "zero", "negative", "no call")
    )
    if what == "unknown":
        call.skill_id = rng.choice(("nosuchskill", "Echo", "echo ", "x" * 300))
    elif what == "empty":
        call.skill_id = ""
    elif what == "type":
        wrong = basic_pb2.SleepParams if call.skill_id == "echo" else basic_pb2.EchoParams
        call.parameters.CopyFrom(packed(wrong()))
        if call.skill_id in ("noop", "returns_none", "wrong_return", "crash", "show_context"):
            call.parameters.CopyFrom(packed(basic_pb2.EchoParams(text="x")))
    elif what == "bytes":
        if call.skill_id in ("noop", "returns_none", "wrong_return", "crash", "show_context"):
            return None  # Empty: any bytes that parse at all are unknown fields, not a flaw
        call.parameters.value = b"\xff\xff\xff\xff"
    elif what == "path":
        call.assignments.add(
            parameter_path=rng.choice(("nosuch", "text[0]", "values[x]", "number.x", "", "a..b")),
            cel_expression="1",
        )
        return f"task {call.skill_id}: a bad assignment path"
    elif what == "cel":
        call.assignments.add(parameter_path="text", cel_expression=CelGrammar(rng).broken())
    elif what == "zero":
        call.timeout.seconds, call.timeout.nanos = 0, 0
        call.timeout.SetInParent()
    elif what == "negative":
        call.timeout.seconds = -rng.randint(1, 10)
    else:
        node.task.ClearField("call_behavior")
    return f"task {call.skill_id or '(no id)'}: {what}"


def _broken_cel(rng: random.Random, tree: bt.BehaviorTree) -> str:
    node = _any_node(rng, tree)
    text = CelGrammar(rng).broken()
    node.decorators.condition.CopyFrom(
        bt.Condition(blackboard=bt.BlackboardExpression(cel_expression=text))
    )
    return f"a CEL condition that does not compile: {text!r}"


def _too_costly(rng: random.Random, tree: bt.BehaviorTree) -> str:
    node = _any_node(rng, tree)
    text = CelGrammar(rng).too_costly()
    node.decorators.condition.CopyFrom(
        bt.Condition(blackboard=bt.BlackboardExpression(cel_expression=text))
    )
    return f"a CEL condition over the cost limit ({len(text)} characters)"


def _constant_not_bool(rng: random.Random, tree: bt.BehaviorTree) -> str:
    node = _any_node(rng, tree)
    text = rng.choice(("1 + 2", '"yes"', "[true]", "3.5", "{}"))
    node.decorators.condition.blackboard.cel_expression = text
    return f"a constant condition that is not a bool: {text}"


def _empty_condition(rng: random.Random, tree: bt.BehaviorTree) -> str:
    node = _any_node(rng, tree)
    node.decorators.condition.SetInParent()
    node.decorators.condition.ClearField(node.decorators.condition.WhichOneof("kind") or "not")
    return "an empty decorator condition"


def _broken_node(rng: random.Random, tree: bt.BehaviorTree) -> str:
    """A node of some kind with a required part missing."""
    node = _any_node(rng, tree)
    leaf = bt.Node(id=99_999, fail=bt.FailNode())
    what = rng.choice(
        (
            "retry without child",
            "loop without do",
            "branch without if",
            "branch without then",
            "selector branch without condition",
            "selector branch without node",
            "fallback try without node",
            "data without operation",
            "data without key",
            "data remove without key",
            "data with a proto of an unknown type",
            "sub_tree without tree",
            "sub_tree without root",
            "parallel with an unknown failure policy",
        )
    )
    kind = node.WhichOneof("kind")
    if kind is not None:
        node.ClearField(kind)
    if what == "retry without child":
        node.retry.max_tries = 1
    elif what == "loop without do":
        node.loop.max_times = 1
    elif what == "branch without if":
        node.branch.then.CopyFrom(leaf)
    elif what == "branch without then":
        getattr(node.branch, "if").blackboard.cel_expression = "true"
    elif what == "selector branch without condition":
        node.selector.branches.add(node=leaf)
    elif what == "selector branch without node":
        node.selector.branches.add().condition.blackboard.cel_expression = "true"
    elif what == "fallback try without node":
        node.fallback.tries.add()
    elif what == "data without operation":
        node.data.SetInParent()
    elif what == "data without key":
        node.data.create_or_update.cel_expression = "1"
    elif what == "data remove without key":
        node.data.remove.SetInParent()
    elif what == "data with a proto of an unknown type":
        node.data.create_or_update.blackboard_key = "i"
        node.data.create_or_update.proto.CopyFrom(
            any_pb2.Any(type_url="type.googleapis.com/no.such.Type", value=b"")
        )
    elif what == "sub_tree without tree":
        node.sub_tree.SetInParent()
    elif what == "sub_tree without root":
        node.sub_tree.tree.name = "rootless"
    else:
        node.parallel.failure_policy = 9  # type: ignore[assignment]
    return what


def _bad_backoff(rng: random.Random, tree: bt.BehaviorTree) -> str | None:
    retries = _nodes(tree, "retry")
    if not retries:
        return None
    backoff = rng.choice(retries).retry.backoff
    what = rng.choice(("negative", "nanos", "multiplier", "max below initial"))
    if what == "negative":
        backoff.initial_delay.seconds = -1
    elif what == "nanos":
        backoff.max_delay.nanos = 1_000_000_000
    elif what == "multiplier":
        backoff.multiplier = rng.choice((0.5, float("nan"), float("inf"), -2.0))
    else:
        backoff.initial_delay.FromMilliseconds(20)
        backoff.max_delay.FromMilliseconds(5)
    return f"a Retry backoff with {what}"


def _bad_tree_id(rng: random.Random, tree: bt.BehaviorTree) -> str:
    trees = [tree] + [n.sub_tree.tree for n in _nodes(tree, "sub_tree")]
    target = rng.choice(trees)
    target.tree_id = rng.choice(("-lead", "has space", "ünï", "a/b", "_x"))
    return f"tree id {target.tree_id!r}"


def _duplicate_tree_id(rng: random.Random, tree: bt.BehaviorTree) -> str:
    node = _any_node(rng, tree)
    tree.tree_id = tree.tree_id or "main"
    inner = bt.BehaviorTree(tree_id=tree.tree_id, root=bt.Node(id=1, fail=bt.FailNode()))
    node.decorators.condition.CopyFrom(bt.Condition(behavior_tree=inner))
    return f"duplicate tree id {tree.tree_id!r}"


def _counter_clash(rng: random.Random, tree: bt.BehaviorTree) -> str:
    node = _any_node(rng, tree)
    inner = bt.Node()
    inner.CopyFrom(node)
    node.Clear()
    node.id = 99_998
    node.loop.max_times = 1
    node.loop.loop_counter_key = "q"
    node.loop.do.id = 99_997
    node.loop.do.retry.retry_counter_key = "q"
    node.loop.do.retry.max_tries = 1
    node.loop.do.retry.child.CopyFrom(inner)
    return "a Retry using its enclosing Loop's counter key"


def _too_deep(rng: random.Random, tree: bt.BehaviorTree) -> str:
    node = _any_node(rng, tree)
    chain = bt.Node(id=90_000, fail=bt.FailNode())
    for level in range(MAX_DEPTH_FLAG + 2):
        chain = bt.Node(id=90_001 + level, sequence=bt.SequenceNode(children=[chain]))
    node.decorators.condition.CopyFrom(bt.Condition(behavior_tree=bt.BehaviorTree(root=chain)))
    return f"a condition tree deeper than --max-depth {MAX_DEPTH_FLAG}"


def _too_many(rng: random.Random, tree: bt.BehaviorTree) -> str:
    node = _any_node(rng, tree)
    inner = bt.BehaviorTree(
        root=bt.Node(
            id=1,
            sequence=bt.SequenceNode(
                children=[bt.Node(id=i + 2, fail=bt.FailNode()) for i in range(MAX_NODES_FLAG)]
            ),
        )
    )
    node.decorators.condition.CopyFrom(bt.Condition(behavior_tree=inner))
    return f"more than --max-nodes {MAX_NODES_FLAG} nodes"


def _no_root(rng: random.Random, tree: bt.BehaviorTree) -> str:
    tree.ClearField("root")
    return "a tree without a root"


def _no_tree(rng: random.Random, tree: bt.BehaviorTree) -> str:
    return "no behavior_tree in the request"


FLAWS: tuple[tuple[Flaw, float], ...] = (
    (_zero_id, 1),
    (_duplicate_id, 2),
    (_no_kind, 1),
    (_task_flaw, 4),
    (_broken_cel, 2),
    (_constant_not_bool, 1),
    (_too_costly, 0.2),
    (_empty_condition, 1),
    (_broken_node, 3),
    (_bad_tree_id, 1),
    (_bad_backoff, 1),
    (_duplicate_tree_id, 1),
    (_counter_clash, 1),
    (_too_deep, 1),
    (_too_many, 0.3),
    (_no_root, 0.3),
    (_no_tree, 0.3),
)


def _edge_timeout(rng: random.Random, tree: bt.BehaviorTree) -> str | None:
    tasks = _nodes(tree, "task")
    if not tasks:
        return None
    timeout = rng.choice(tasks).task.call_behavior.timeout
    if rng.random() < 0.5:
        timeout.seconds, timeout.nanos = 1, 1_500_000_000
        return "a timeout Duration with out-of-range nanos"
    timeout.seconds = rng.choice((9_000_000_000, 2**63 - 1, 315_576_000_001))
    return f"a timeout of {timeout.seconds} s"


def inject(rng: random.Random, tree: bt.BehaviorTree) -> tuple[str, str]:
    """Change the tree so that it is refused (or may be); returns (what, expect)."""
    if rng.random() < 0.08:
        what = _edge_timeout(rng, tree)
        if what is not None:
            return what, "either"
    while True:
        flaw = rng.choices([f for f, _ in FLAWS], [w for _, w in FLAWS])[0]
        what = flaw(rng, tree)
        if what is not None:
            return what, "invalid"

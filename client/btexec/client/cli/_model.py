"""A behavior tree as the command line shows it: nodes, edges with labels, states by key.

The live view of `btexec run` and every picture of `btexec graph` are drawn
from this one walk over the proto, so they agree on what a node is called and
how conditions, branches and subtrees appear.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

from btexec.v1 import behavior_tree_pb2 as bt

NodeKey = tuple[str, int]  # (tree_id, node_id), as events name nodes


@dataclass
class Edge:
    """A parent-to-child link; `label` says the child's role (then, else, a condition...)."""

    child: NodeView
    label: str = ""
    # A condition's subtree, rather than a child that runs as part of the parent.
    condition: bool = False


@dataclass
class NodeView:
    tree_id: str
    node: bt.Node
    kind: str
    # One line under the name: the skill called, the loop's limit, the failure message...
    detail: str
    # The decorator condition as text, if the node has one.
    guard: str
    edges: list[Edge] = field(default_factory=list)
    # Set on a subtree's root: the tree's name.
    tree_name: str = ""

    @property
    def key(self) -> NodeKey:
        return (self.tree_id, self.node.id)

    @property
    def title(self) -> str:
        return self.node.name or self.kind


def build(tree: bt.BehaviorTree) -> NodeView:
    """The view of `tree`, its subtrees and condition subtrees included."""
    view = _node(tree.root, tree.tree_id)
    view.tree_name = tree.name
    return view


def walk(view: NodeView) -> Iterator[NodeView]:
    """Every node, depth first, parents before children."""
    yield view
    for edge in view.edges:
        yield from walk(edge.child)


def condition_text(condition: bt.Condition) -> str:
    """A condition as a line of text: CEL as written, compounds spelled out."""
    kind = condition.WhichOneof("kind")
    if kind == "blackboard":
        return condition.blackboard.cel_expression
    if kind == "behavior_tree":
        name = condition.behavior_tree.name or condition.behavior_tree.root.name
        return f"tree {name!r} succeeds" if name else "subtree succeeds"
    if kind in ("all_of", "any_of"):
        parts = [condition_text(c) for c in getattr(condition, kind).conditions]
        if not parts:
            return "true" if kind == "all_of" else "false"
        joiner = " && " if kind == "all_of" else " || "
        return joiner.join(f"({p})" if len(parts) > 1 else p for p in parts)
    if kind == "not":
        return f"!({condition_text(getattr(condition, 'not'))})"
    if kind == "status_match":
        match = condition.status_match
        return f"{match.blackboard_key} is ({match.component or '*'}, {match.code or '*'})"
    return "true"


def _condition_edges(condition: bt.Condition, label: str) -> list[Edge]:
    """Edges to the subtrees a condition runs (behavior_tree conditions, at any depth)."""
    kind = condition.WhichOneof("kind")
    if kind == "behavior_tree":
        child = build(condition.behavior_tree)
        return [Edge(child, label, condition=True)]
    if kind in ("all_of", "any_of"):
        edges = []
        for inner in getattr(condition, kind).conditions:
            edges += _condition_edges(inner, label)
        return edges
    if kind == "not":
        return _condition_edges(getattr(condition, "not"), label)
    return []


def _node(node: bt.Node, tree_id: str) -> NodeView:
    kind = node.WhichOneof("kind") or "empty"
    guard = ""
    edges: list[Edge] = []
    if node.HasField("decorators") and node.decorators.HasField("condition"):
        guard = condition_text(node.decorators.condition)
        edges += _condition_edges(node.decorators.condition, "guard")
    detail = ""

    def child(message: bt.Node, label: str = "") -> None:
        edges.append(Edge(_node(message, tree_id), label))

    if kind == "task":
        call = node.task.call_behavior
        detail = call.skill_id
        if call.return_value_name:
            detail += f" -> {call.return_value_name}"
        if node.task.HasField("called_tree"):  # a registered tree's copy (docs/trees.md)
            edges.append(Edge(build(node.task.called_tree), "calls"))
    elif kind == "sequence":
        for item in node.sequence.children:
            child(item)
    elif kind == "parallel":
        policy = node.parallel.failure_policy
        if policy == bt.ParallelNode.FAILURE_POLICY_WAIT_FOR_ALL:
            detail = "wait for all"
        for item in node.parallel.children:
            child(item)
    elif kind == "selector":
        for branch in node.selector.branches:
            text = condition_text(branch.condition)
            edges += _condition_edges(branch.condition, f"if {text}")
            child(branch.node, f"if {text}")
    elif kind == "fallback":
        for attempt in node.fallback.tries:
            label = ""
            if attempt.HasField("condition"):
                label = f"if {condition_text(attempt.condition)}"
                edges += _condition_edges(attempt.condition, label)
            child(attempt.node, label)
    elif kind == "retry":
        retry = node.retry
        detail = f"max {retry.max_tries} tries" if retry.max_tries else "unlimited tries"
        if retry.HasField("child"):
            child(retry.child, "try")
        if retry.HasField("recovery"):
            child(retry.recovery, "recovery")
    elif kind == "loop":
        loop = node.loop
        parts = []
        if loop.HasField("while"):
            text = condition_text(getattr(loop, "while"))
            parts.append(f"while {text}")
            edges += _condition_edges(getattr(loop, "while"), "while")
        if loop.max_times:
            parts.append(f"max {loop.max_times} times")
        if loop.HasField("for_each"):
            spec = loop.for_each
            items = spec.generator_cel_expression or f"{len(spec.protos.items)} protos"
            parts.append(f"for each {spec.value_blackboard_key} in {items}")
        detail = ", ".join(parts) or "until do fails"
        if loop.HasField("do"):
            child(loop.do, "do")
    elif kind == "branch":
        choice = node.branch
        text = condition_text(getattr(choice, "if"))
        detail = f"if {text}"
        edges += _condition_edges(getattr(choice, "if"), "if")
        if choice.HasField("then"):
            child(choice.then, "then")
        if choice.HasField("else"):
            child(getattr(choice, "else"), "else")
    elif kind == "data":
        operation = node.data.WhichOneof("operation")
        if operation == "create_or_update":
            update = node.data.create_or_update
            source = (
                update.cel_expression
                if update.WhichOneof("value") == "cel_expression"
                else update.proto.type_url.rsplit("/", 1)[-1]
            )
            detail = f"{update.blackboard_key} = {source}"
        elif operation == "remove":
            detail = f"remove {node.data.remove.blackboard_key}"
    elif kind == "fail":
        detail = node.fail.failure_message
    elif kind == "sub_tree":
        sub = build(node.sub_tree.tree)
        detail = f"tree {node.sub_tree.tree.name!r}" if node.sub_tree.tree.name else ""
        edges.append(Edge(sub, "subtree"))
    elif kind == "debug":
        detail = "fail on resume" if node.debug.fail_on_resume else "breakpoint"
    if node.HasField("decorators") and node.decorators.HasField("on_failure"):
        emit = node.decorators.on_failure.emit_extended_status
        wrap = emit.extended_status
        status = f" as ({wrap.component}, {wrap.code})" if emit.HasField("extended_status") else ""
        detail = f"{detail}; " if detail else ""
        detail += f"on failure: status{status} -> {emit.to_blackboard_key}"
    return NodeView(tree_id, node, kind.replace("_", " "), detail, guard, edges)

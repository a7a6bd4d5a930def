"""The compile-time cost estimate: the worst case of an expression, before it ever runs.

Modelled on cel-go's cost estimator: every node costs one unit; a comprehension multiplies the
cost of its body by the size of the list or map it iterates (nested ones multiply again);
``+`` of lists and text costs the size of its result; comparisons, ``in`` and text functions
cost the sizes they traverse. Units are the run-time meter's (``cost.py``).

Sizes come from literals (``[1, 2, 3]`` has 3 elements, ``'abc'`` 3 characters, and what
``+``, ``map()`` and ``filter()`` build from them). A blackboard value's size is unknown when the
tree is created; it counts as one element (or one text unit), so an estimate over blackboard
values is what the expression costs when they are that small: the least it can cost once they
are not empty. Whatever depends on their real sizes is charged by the meter when it runs.

The estimate also yields what the meter needs: the node count of the whole expression and of
each comprehension body (``Estimate.nodes`` and ``Estimate.step_costs``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import lark
from btexec.server.cel.cost import size
from btexec.server.cel.pacing import EVERY, pause
from btexec.server.cel.tree import Tree, _unwrap, subtrees

_COMPREHENSIONS = frozenset({"map", "filter", "all", "exists", "exists_one", "existsOne"})
_TWO_VARIABLE = frozenset(
    {"all", "exists", "exists_one", "existsOne", "transformList", "transformMap"}
    | {"transformMapEntry"}
)
_TRAVERSING = frozenset({"contains", "startsWith", "endsWith", "string", "bytes"})
_MAX_REDUCE_ROUNDS = 4096  # a literal list is shorter (the text is at most 4096 characters)


@dataclass(frozen=True)
class Value:
    """What the estimator knows of a value: its size (cost units), elements and kind.

    ``kind`` is "scalar", "text", "list", "map" or "unknown" (a blackboard value, or what is
    selected from one): only the kind decides whether ``+`` concatenates.
    """

    size: float = 1.0
    element: Value | None = None  # of a list, or the keys of a map
    kind: str = "scalar"

    def join(self, other: Value) -> Value:
        """The larger of two possible values (a ?: b, the elements of a list literal)."""
        if self.element is None or other.element is None:
            element = self.element or other.element
        else:
            element = self.element.join(other.element)
        kind = self.kind if self.kind == other.kind else "unknown"
        return Value(max(self.size, other.size), element, kind)


_SCALAR = Value()
_UNKNOWN = Value(kind="unknown")


@dataclass
class Estimate:
    """The worst-case cost of an expression, and the node counts the meter charges."""

    cost: float
    nodes: int
    step_costs: dict[int, int] = field(default_factory=dict)


def estimate(root: Tree, literals: dict[int, Any], give_up_above: float) -> Estimate:
    """Estimates ``root`` (a compacted parse tree); stops refining above ``give_up_above``."""
    walker = _Walker(literals, give_up_above)
    cost, _ = walker.walk(root, {})
    return Estimate(cost, _count(root), walker.step_costs)


def _count(tree: Tree) -> int:
    return sum(1 for _ in subtrees(tree))


Scope = dict[str, Value]


class _Walker:
    def __init__(self, literals: dict[int, Any], give_up_above: float) -> None:
        self.literals = literals
        self.give_up_above = give_up_above
        self.step_costs: dict[int, int] = {}
        self.walked = 0

    def _step_cost(self, body: Any) -> None:
        """What the meter charges each step of a comprehension over ``body``: its nodes."""
        if id(body) not in self.step_costs:
            self.step_costs[id(body)] = _count(body) if isinstance(body, lark.Tree) else 1

    def walk(self, node: Any, scope: Scope) -> tuple[float, Value]:
        """(cost, value) of evaluating ``node`` once."""
        self.walked += 1
        if self.walked % EVERY == 0:
            pause()
        if not isinstance(node, lark.Tree):
            return 0.0, _SCALAR  # a token (a name, an operator)
        method: Callable[[Tree, Scope], tuple[float, Value]] | None = getattr(
            self, "_" + str(node.data), None
        )
        if method is not None:
            return method(node, scope)
        return self._children(node, scope)

    def _children(self, node: Tree, scope: Scope) -> tuple[float, Value]:
        cost = 1.0
        for child in node.children:
            cost += self.walk(child, scope)[0]
        return cost, _SCALAR

    # ------------------------------------------------------------------ leaves

    def _literal(self, node: Tree, scope: Scope) -> tuple[float, Value]:
        value = self.literals.get(id(node))
        if isinstance(value, str | bytes):
            return 1.0, Value(float(size(value)), kind="text")
        return 1.0, _SCALAR

    def _ident(self, node: Tree, scope: Scope) -> tuple[float, Value]:
        return 1.0, scope.get(str(node.children[0]), _UNKNOWN)

    def _primary(self, node: Tree, scope: Scope) -> tuple[float, Value]:
        cost, value = self.walk(node.children[0], scope)
        return cost + 1.0, value

    def _paren_expr(self, node: Tree, scope: Scope) -> tuple[float, Value]:
        cost, value = self.walk(node.children[0], scope)
        return cost + 1.0, value

    # ------------------------------------------------------------- aggregates

    def _list_lit(self, node: Tree, scope: Scope) -> tuple[float, Value]:
        if not node.children:
            return 1.0, Value(1.0, kind="list")
        cost, values = self._items(node.children[0], scope)
        return cost + 1.0 + len(values), Value(len(values) + 1.0, _join(values), "list")

    def _map_lit(self, node: Tree, scope: Scope) -> tuple[float, Value]:
        if not node.children:
            return 1.0, Value(1.0, kind="map")
        cost, values = self._items(node.children[0], scope)
        keys = values[0::2]
        return cost + 1.0 + len(keys), Value(len(keys) + 1.0, _join(keys), "map")

    def _items(self, exprlist: Any, scope: Scope) -> tuple[float, list[Value]]:
        cost = 1.0
        values: list[Value] = []
        for child in getattr(exprlist, "children", []):
            item_cost, value = self.walk(child, scope)
            cost += item_cost
            values.append(value)
        return cost, values

    # --------------------------------------------------------------- operators

    def _expr(self, node: Tree, scope: Scope) -> tuple[float, Value]:
        if len(node.children) != 3:
            return self._children(node, scope)
        condition = self.walk(node.children[0], scope)[0]
        yes_cost, yes = self.walk(node.children[1], scope)
        no_cost, no = self.walk(node.children[2], scope)
        return 1.0 + condition + max(yes_cost, no_cost), yes.join(no)

    def _binary(self, node: Tree, scope: Scope) -> tuple[float, Value]:
        if len(node.children) != 2:
            return self._children(node, scope)
        op_tree, right_tree = node.children
        left_cost, left = self.walk(op_tree.children[0], scope)
        right_cost, right = self.walk(right_tree, scope)
        cost = 2.0 + left_cost + right_cost
        operator = str(op_tree.data)
        if operator == "addition_add" and not left.kind == right.kind == "scalar":
            # Possibly list or text concatenation: the copy it makes.
            both = left.size + right.size
            kinds = {left.kind, right.kind}
            kind = next((k for k in ("list", "text") if k in kinds), "unknown")
            return cost + both, Value(both, left.join(right).element, kind)
        if operator.startswith("relation"):  # ==, !=, in and ordering traverse their operands
            return cost + left.size + right.size, _SCALAR
        return cost, _SCALAR

    _relation = _binary
    _addition = _binary
    _multiplication = _binary

    # ------------------------------------------------------------ selections

    def _member_dot(self, node: Tree, scope: Scope) -> tuple[float, Value]:
        cost, target = self.walk(node.children[0], scope)
        return cost + 1.0, _SCALAR if target.kind == "scalar" else _UNKNOWN

    def _member_index(self, node: Tree, scope: Scope) -> tuple[float, Value]:
        cost, target = self.walk(node.children[0], scope)
        index_cost, _ = self.walk(node.children[1], scope)
        return cost + index_cost + 1.0, target.element or _UNKNOWN

    def _ident_arg(self, node: Tree, scope: Scope) -> tuple[float, Value]:
        name = str(node.children[0])
        cost, values = self._items(node.children[1] if len(node.children) > 1 else None, scope)
        cost += 1.0
        if name == "dyn" and values:
            return cost, values[0]
        if name in ("string", "bytes"):
            return cost + _traversal(name, values), Value(_largest(values), kind="text")
        if name in _TRAVERSING or name == "matches":
            return cost + _traversal(name, values), _SCALAR
        return cost, _SCALAR

    def _member_dot_arg(self, node: Tree, scope: Scope) -> tuple[float, Value]:
        name = str(node.children[1])
        args = node.children[2].children if len(node.children) > 2 else []
        if name in _COMPREHENSIONS and len(args) == 2:
            return self._comprehension(name, node.children[0], args, scope)
        if name in _TWO_VARIABLE and len(args) in (3, 4) and name != "map":
            return self._comprehension2(name, node.children[0], args, scope)
        if name == "reduce" and len(args) == 4:
            return self._reduce(node.children[0], args, scope)
        cost, target = self.walk(node.children[0], scope)
        arg_cost, values = self._items(node.children[2] if len(node.children) > 2 else None, scope)
        cost += arg_cost + 1.0
        if name == "min":
            return cost + target.size, target.element or _UNKNOWN
        if name in _TRAVERSING or name == "matches":
            return cost + _traversal(name, [target, *values]), _SCALAR
        return cost, _SCALAR

    def _comprehension(
        self, name: str, target_tree: Any, args: list[Any], scope: Scope
    ) -> tuple[float, Value]:
        target_cost, target = self.walk(target_tree, scope)
        variable = _variable(args[0])
        element = target.element or _UNKNOWN
        body = args[1]
        inner = dict(scope)
        if variable is not None:
            inner[variable] = element
        body_cost, body_value = self.walk(body, inner)
        self._step_cost(body)
        steps = max(target.size - 1.0, 1.0)
        cost = 1.0 + target_cost + steps * (2.0 + body_cost)
        if name == "map":
            return cost, Value(steps + 1.0, body_value, "list")
        if name == "filter":
            return cost, Value(steps + 1.0, element, "list")
        return cost, _SCALAR

    def _comprehension2(
        self, name: str, target_tree: Any, args: list[Any], scope: Scope
    ) -> tuple[float, Value]:
        """Two-variable comprehensions: each step evaluates the filter (if any) and the body."""
        target_cost, target = self.walk(target_tree, scope)
        inner = dict(scope)
        for position, element in ((0, _SCALAR), (1, target.element or _UNKNOWN)):
            variable = _variable(args[position])
            if variable is not None:
                inner[variable] = element
        body = args[-1]
        step = 2.0
        nodes = 0
        value = _SCALAR
        for part in args[2:]:
            part_cost, value = self.walk(part, inner)
            step += part_cost
            nodes += _count(part) if isinstance(part, lark.Tree) else 1
        self.step_costs[id(body)] = nodes  # the meter charges the filter's nodes too
        steps = max(target.size - 1.0, 1.0)
        cost = 1.0 + target_cost + steps * step
        if name == "transformList":
            return cost, Value(steps + 1.0, value, "list")
        if name in ("transformMap", "transformMapEntry"):
            return cost, Value(steps + 1.0, target.element, "map")
        return cost, _SCALAR

    def _reduce(self, target_tree: Any, args: list[Any], scope: Scope) -> tuple[float, Value]:
        """celpy's ``reduce(acc, item, init, body)``: the accumulator may grow every round."""
        target_cost, target = self.walk(target_tree, scope)
        init_cost, accumulator = self.walk(args[2], scope)
        acc_name, item_name, body = _variable(args[0]), _variable(args[1]), args[3]
        self._step_cost(body)
        cost = 1.0 + target_cost + init_cost
        rounds = int(min(max(target.size - 1.0, 1.0), _MAX_REDUCE_ROUNDS))
        for done in range(rounds):
            inner = dict(scope)
            if item_name is not None:
                inner[item_name] = target.element or _UNKNOWN
            if acc_name is not None:
                inner[acc_name] = accumulator
            body_cost, grown = self.walk(body, inner)
            cost += 2.0 + body_cost
            if grown == accumulator or cost > self.give_up_above:
                cost += (rounds - done - 1) * (2.0 + body_cost)  # the same from now on
                break
            accumulator = grown
        return cost, accumulator


def _join(values: list[Value]) -> Value | None:
    if not values:
        return None
    joined = values[0]
    for value in values[1:]:
        joined = joined.join(value)
    return joined


def _largest(values: list[Value]) -> float:
    return max((v.size for v in values), default=1.0)


def _traversal(name: str, values: list[Value]) -> float:
    if name == "matches" and len(values) == 2:
        return values[0].size * values[1].size
    return sum(v.size for v in values)


def _variable(tree: Any) -> str | None:
    node = _unwrap(tree)
    if isinstance(node, lark.Tree) and node.data == "primary":
        child = node.children[0]
        if isinstance(child, lark.Tree) and child.data == "ident":
            return str(child.children[0])
    return None

"""Conditions: anything that evaluates to a boolean.

They gate nodes as decorators and drive Loop (while), Branch (if), Selector
branches and Fallback tries. A Blackboard condition is CEL text; a
SubTreeCondition is true iff its tree succeeds; AllOf ([] is true), AnyOf ([] is
false) and Not combine them.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterable
from typing import TYPE_CHECKING, Self

from btexec.client.blackboard_value import BlackboardValue, CelExpression, shape_of
from btexec.client.ids import Build
from btexec.v1 import behavior_tree_pb2 as bt_pb2

if TYPE_CHECKING:
    from btexec.client.tree import TreeLike


class Condition(ABC):
    """The base of every condition; ``proto()`` gives the btexec.v1.Condition."""

    def proto(self) -> bt_pb2.Condition:
        return self.build(Build())

    @abstractmethod
    def build(self, build: Build) -> bt_pb2.Condition:
        """The proto, with any subtree built within the given build."""


ConditionLike = Condition | str | BlackboardValue | CelExpression | bool


def as_condition(value: ConditionLike, where: str = "condition") -> Condition:
    """A Condition as given, or a Blackboard condition from CEL text, a reference or a bool."""
    if isinstance(value, Condition):
        return value
    if isinstance(value, bool):
        return Blackboard("true" if value else "false")
    if isinstance(value, str | BlackboardValue | CelExpression):
        return Blackboard(value)
    raise TypeError(
        f"{where}: expected a condition (BT.Blackboard, BT.SubTreeCondition, BT.AllOf, "
        f"BT.AnyOf, BT.Not), CEL text or a blackboard reference, not {type(value).__name__}"
    )


class Blackboard(Condition):
    """A CEL expression over the blackboard that must evaluate to a bool.

    ``BT.Blackboard('estimate_pose_result.score > 0.75')``, or a reference to a
    bool value, or an f-string over references.
    """

    def __init__(self, cel_expression: str | BlackboardValue | CelExpression) -> None:
        if not isinstance(cel_expression, str | BlackboardValue | CelExpression):
            raise TypeError(
                "BT.Blackboard takes CEL text or a blackboard reference, not "
                f"{type(cel_expression).__name__}"
            )
        if isinstance(cel_expression, BlackboardValue):
            shape = shape_of(cel_expression)
            is_bool = shape.kind == "scalar" and shape.cel_type == "bool"
            if shape.kind != "dynamic" and not is_bool:
                raise TypeError(
                    f"BT.Blackboard({cel_expression}): a condition needs a bool, and "
                    f"{cel_expression} is {shape.describe()}; compare it, e.g. "
                    f"BT.Blackboard(f'{{{cel_expression}}} > 0.5')"
                )
        self.cel_expression = str(cel_expression)
        if not self.cel_expression.strip():
            raise ValueError("BT.Blackboard: the CEL expression is empty")

    def build(self, build: Build) -> bt_pb2.Condition:
        return bt_pb2.Condition(
            blackboard=bt_pb2.BlackboardExpression(cel_expression=self.cel_expression)
        )

    def __repr__(self) -> str:
        return f"Blackboard({self.cel_expression!r})"


class _Compound(Condition):
    _field: str

    def __init__(self, conditions: Iterable[ConditionLike] | None = None) -> None:
        self.conditions: list[Condition] = []
        self.set_conditions(conditions or [])

    def set_conditions(self, conditions: Iterable[ConditionLike]) -> Self:
        name = type(self).__name__
        if isinstance(conditions, Condition | str | BlackboardValue | CelExpression):
            raise TypeError(f"{name} takes a list of conditions, not a single one")
        self.conditions = [
            as_condition(condition, f"{name} condition {index}")
            for index, condition in enumerate(conditions)
        ]
        return self

    def build(self, build: Build) -> bt_pb2.Condition:
        message = bt_pb2.Condition()
        compound = getattr(message, self._field)
        compound.SetInParent()
        for condition in self.conditions:
            compound.conditions.append(condition.build(build))
        return message

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.conditions!r})"


class AllOf(_Compound):
    """True iff every condition holds; an empty list is true."""

    _field = "all_of"


class AnyOf(_Compound):
    """True as soon as one condition holds; an empty list is false."""

    _field = "any_of"


class Not(Condition):
    """True iff the condition is false."""

    def __init__(self, condition: ConditionLike) -> None:
        self.condition = as_condition(condition, "BT.Not")

    def build(self, build: Build) -> bt_pb2.Condition:
        message = bt_pb2.Condition()
        getattr(message, "not").CopyFrom(self.condition.build(build))
        return message

    def __repr__(self) -> str:
        return f"Not({self.condition!r})"


class SubTreeCondition(Condition):
    """True iff the tree succeeds; false if it fails. The tree may call skills.

    Takes a BehaviorTree, a node, a skill instance or a list (a Sequence). The
    tree is its own id space with its own tree_id.
    """

    def __init__(self, tree: TreeLike) -> None:
        from btexec.client.tree import as_tree  # tree.py builds on conditions.py

        self.tree = as_tree(tree, "BT.SubTreeCondition")

    def build(self, build: Build) -> bt_pb2.Condition:
        return bt_pb2.Condition(behavior_tree=self.tree.build(build))

    def __repr__(self) -> str:
        return f"SubTreeCondition({self.tree!r})"

"""Conditions: decorators, Loop `while`, Branch `if`, Selector branches, Fallback tries.

- blackboard: a CEL expression that must be a bool (literals skip the engine);
- all_of: every condition holds (empty: true); any_of: stops at the first
  that holds (empty: false); not: negation;
- behavior_tree: holds iff the subtree succeeds (its failure is not an error).

A CEL error at run time raises ConditionError; the node that evaluated the
condition fails with it. A costly CEL condition continues off the event loop once it
has spent its inline share (see ``cel.Expression.evaluate_async``), within the cost limit.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, ClassVar, Protocol

from btexec.server.cel import CelError, Expression

if TYPE_CHECKING:
    from btexec.server.context import ExecutionContext
    from btexec.server.nodes.base import RuntimeNode


class ConditionError(Exception):
    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class Condition(Protocol):
    async def holds(self, ctx: ExecutionContext) -> bool: ...

    def describe(self) -> str: ...


class CelCondition:
    __slots__ = ("expression",)

    def __init__(self, expression: Expression) -> None:
        self.expression = expression

    async def holds(self, ctx: ExecutionContext) -> bool:
        try:
            return await self.expression.evaluate_bool_async(ctx.blackboard)
        except CelError as error:
            raise ConditionError(f"condition '{self.expression.text}': {error}") from None

    def describe(self) -> str:
        return f"'{self.expression.text}'"


class _Junction:
    """all_of and any_of: in order, stopping at the first condition that holds `decisive`
    (all_of: one false, any_of: one true), which is then the answer; else `not decisive`
    (empty: all_of true, any_of false)."""

    __slots__ = ("conditions",)
    decisive: ClassVar[bool]
    word: ClassVar[str]

    def __init__(self, conditions: Sequence[Condition]) -> None:
        self.conditions = tuple(conditions)

    async def holds(self, ctx: ExecutionContext) -> bool:
        decisive = self.decisive
        for condition in self.conditions:
            if bool(await condition.holds(ctx)) is decisive:
                return decisive
        return not decisive

    def describe(self) -> str:
        return f"{self.word}(" + ", ".join(c.describe() for c in self.conditions) + ")"


class AllOf(_Junction):
    __slots__ = ()
    decisive = False
    word = "all_of"


class AnyOf(_Junction):
    __slots__ = ()
    decisive = True
    word = "any_of"


class Not:
    __slots__ = ("condition",)

    def __init__(self, condition: Condition) -> None:
        self.condition = condition

    async def holds(self, ctx: ExecutionContext) -> bool:
        return not await self.condition.holds(ctx)

    def describe(self) -> str:
        return f"not({self.condition.describe()})"


class SubTreeCondition:
    __slots__ = ("root", "tree_id")

    def __init__(self, root: RuntimeNode, tree_id: str) -> None:
        self.root = root
        self.tree_id = tree_id

    async def holds(self, ctx: ExecutionContext) -> bool:
        return await self.root.run(ctx) is None

    def describe(self) -> str:
        return f"subtree '{self.tree_id}'"

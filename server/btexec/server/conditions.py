"""Conditions: decorators, Loop `while`, Branch `if`, Selector branches, Fallback tries.

- blackboard: a CEL expression that must be a bool (literals skip the engine);
- all_of: every condition holds (empty: true); any_of: stops at the first
  that holds (empty: false); not: negation;
- behavior_tree: holds iff the subtree succeeds (its failure is not an error).

A CEL error at run time raises ConditionError; the node that evaluated the
condition fails with it. A costly CEL condition continues off the event loop once it
has spent its inline share (see ``cel.Expression.evaluate_async``), within the cost limit.

`holds_now` answers without a coroutine when the condition is a bare blackboard key or a
literal (a Branch on a flag, a Loop's while): the evaluation `holds` would do, less the
three coroutines around it (~1 us of a Branch's run, bench/control_flow.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, ClassVar, Protocol

from btexec.server.cel import CelCostError, CelError, Expression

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


INLINE_ESTIMATE = 1.0
"""The cost estimate (cel/estimate.py) of an expression of one node: a bare key or a literal,
whose evaluation `holds_now` may do without a coroutine. It reads one value at most, so it
never spends the inline cost; a value too big to read inline raises CelCostError at once."""


class CelCondition:
    __slots__ = ("expression", "inline")

    def __init__(self, expression: Expression) -> None:
        self.expression = expression
        self.inline = expression.cost_estimate <= INLINE_ESTIMATE

    async def holds(self, ctx: ExecutionContext) -> bool:
        try:
            return await self.expression.evaluate_bool_async(ctx.blackboard)
        except CelError as error:
            raise ConditionError(f"condition '{self.expression.text}': {error}") from None

    def holds_now(self, ctx: ExecutionContext) -> bool | None:
        """What `holds` answers, when it can be answered on the spot; None when `holds` must
        be awaited instead (a costly expression, or a value only read in slices: `holds`
        then starts the same evaluation again, as evaluate_bool_async does after its inline
        try)."""
        if not self.inline:
            return None
        try:
            return self.expression.evaluate_bool(ctx.blackboard)
        except CelCostError:
            return None
        except CelError as error:
            raise ConditionError(f"condition '{self.expression.text}': {error}") from None

    def describe(self) -> str:
        return f"'{self.expression.text}'"


def holds_now(condition: Condition, ctx: ExecutionContext) -> bool | None:
    """`condition.holds(ctx)` answered without a coroutine, or None: await `holds` instead.
    Raises ConditionError as `holds` does."""
    if type(condition) is CelCondition:
        return condition.holds_now(ctx)
    return None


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

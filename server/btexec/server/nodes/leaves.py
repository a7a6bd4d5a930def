"""Data, Fail and Debug: leaves that do not call skills.

Data: writes one blackboard value (a given proto, or a CEL expression's
result) or removes one key (removing a missing key succeeds).
Fail: always fails with its message (FAIL_NODE).
Debug: suspends the operation when it runs; on resume succeeds, or fails
(FAILED_ON_RESUME) when fail_on_resume is set.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from btexec.server.blackboard import Prepared
from btexec.server.cel import Expression
from btexec.server.failures import Failure
from btexec.server.nodes.base import RUNNING, SUSPENDED, RuntimeNode
from btexec.server.nodes.building import Site
from btexec.server.nodes.evaluation import evaluated, expression_failed
from btexec.skills.quoting import quote
from btexec.v1 import behavior_tree_pb2 as bt
from google.protobuf import any_pb2

if TYPE_CHECKING:
    from btexec.server.context import ExecutionContext

R = bt.FailureReason


class SetValue(RuntimeNode):
    __slots__ = ("expression", "key", "prepared", "value")

    def __init__(
        self,
        tree_id: str,
        node_id: int,
        name: str,
        key: str,
        value: any_pb2.Any | None,
        expression: Expression | None,
    ) -> None:
        super().__init__(tree_id, node_id, name)
        self.key = key
        self.value = value
        self.expression = expression
        self.instant = value is not None
        self.inline_runs = 1 if self.instant else 0
        # A literal is written as it is every time: prepared (blackboard.Prepared) at its
        # second write, when it turns out to be written again (a Loop's); False: never
        # written, True: written once. Not when compiled, nor at a first write: most nodes
        # run once, or never, and a kept Prepared is two more objects for the collector.
        self.prepared: Prepared | bool = False

    def execute_now(self, ctx: ExecutionContext) -> Failure | None:
        assert self.value is not None
        prepared = self.prepared
        if isinstance(prepared, Prepared):
            ctx.blackboard.set_prepared(prepared, node=self)
        elif prepared:
            self.prepared = prepared = Prepared(self.key, self.value)
            ctx.blackboard.set_prepared(prepared, node=self)
        else:
            self.prepared = True
            ctx.blackboard.set_any(self.key, self.value, node=self)
        return None

    async def execute(self, ctx: ExecutionContext) -> Failure | None:
        if self.value is not None:
            return self.execute_now(ctx)
        assert self.expression is not None
        what = f"expression {quote(self.expression.text)}"
        result = await evaluated(self, self.expression, ctx.blackboard, what)  # in slices
        if isinstance(result, Failure):
            return result
        try:
            ctx.blackboard.set_cel(self.key, result, node=self)
        except (TypeError, ValueError) as error:
            return expression_failed(self, what, f"cannot store result: {error}")
        return None


class RemoveValue(RuntimeNode):
    __slots__ = ("key",)

    def __init__(self, tree_id: str, node_id: int, name: str, key: str) -> None:
        super().__init__(tree_id, node_id, name)
        self.key = key
        self.instant = True
        self.inline_runs = 1

    def execute_now(self, ctx: ExecutionContext) -> Failure | None:
        ctx.blackboard.remove(self.key, node=self)
        return None


class Fail(RuntimeNode):
    __slots__ = ("message",)

    def __init__(self, tree_id: str, node_id: int, name: str, message: str) -> None:
        super().__init__(tree_id, node_id, name)
        self.message = message or "Fail node"
        self.instant = True
        self.inline_runs = 1

    def execute_now(self, ctx: ExecutionContext) -> Failure | None:
        return self.fail(R.FAILURE_REASON_FAIL_NODE, self.message)


class Debug(RuntimeNode):
    __slots__ = ("fail_on_resume",)

    def __init__(self, tree_id: str, node_id: int, name: str, fail_on_resume: bool) -> None:
        super().__init__(tree_id, node_id, name)
        self.fail_on_resume = fail_on_resume

    async def execute(self, ctx: ExecutionContext) -> Failure | None:
        self.transition(ctx, SUSPENDED)
        ctx.suspend_requested = True  # Parallel siblings stop at their next node boundary
        await ctx.hold()
        self.transition(ctx, RUNNING)
        if self.fail_on_resume:
            return self.fail(R.FAILURE_REASON_FAILED_ON_RESUME, "resumed with fail_on_resume")
        return None


def build_fail(node: bt.Node, site: Site) -> RuntimeNode:
    return Fail(*site.args, node.fail.failure_message)


def build_debug(node: bt.Node, site: Site) -> RuntimeNode:
    return Debug(*site.args, node.debug.fail_on_resume)

"""Selector, Fallback and Branch: nodes that choose what runs.

Selector: evaluates branch conditions in order and runs the first branch
whose condition holds, taking its outcome (no fall-through). No condition
holds: fails (NO_BRANCH_SELECTED).

Fallback: tries in order; a try fails when its condition is false or its node
fails, and then the next try runs. Succeeds at the first success; fails when
all fail (empty: fails).

Branch: runs `then` when `if` holds, else `else`; a missing `else` for a
false condition succeeds.

A condition that fails to evaluate fails the node (EXPRESSION_ERROR).

A restart from a node under a Selector or Branch (debugging.py) replays the choice the last
execution made: the conditions are not evaluated again.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING, cast

from btexec.server.conditions import CelCondition, Condition, ConditionError, holds_now
from btexec.server.failures import Failure
from btexec.server.nodes.base import LATER, Later, RuntimeNode, inline_total, monotonic
from btexec.server.nodes.building import Site, TreeError
from btexec.v1 import behavior_tree_pb2 as bt

if TYPE_CHECKING:
    from btexec.server.context import ExecutionContext

R = bt.FailureReason


class Selector(RuntimeNode):
    __slots__ = ("branches",)

    def __init__(
        self,
        tree_id: str,
        node_id: int,
        name: str,
        branches: tuple[tuple[Condition, RuntimeNode], ...],
    ) -> None:
        super().__init__(tree_id, node_id, name)
        self.branches = branches

    async def execute(self, ctx: ExecutionContext) -> Failure | None:
        replay = ctx.debugger.choice(self) if ctx.debugger is not None else None
        if replay is not None:  # a restart from a node of this branch (debugging.py)
            failure = await replay.run(ctx)
            return None if failure is None else self.child_failed(replay, failure, "branch")
        for condition, node in self.branches:
            try:
                holds = holds_now(condition, ctx)
                if holds is None:
                    holds = await condition.holds(ctx)
            except ConditionError as error:
                return self.fail(R.FAILURE_REASON_EXPRESSION_ERROR, error.message)
            if holds:
                failure = await node.run(ctx)
                return None if failure is None else self.child_failed(node, failure, "branch")
        return self.fail(
            R.FAILURE_REASON_NO_BRANCH_SELECTED,
            f"none of the {len(self.branches)} branch conditions holds",
        )


class Fallback(RuntimeNode):
    __slots__ = ("tries",)

    def __init__(
        self,
        tree_id: str,
        node_id: int,
        name: str,
        tries: tuple[tuple[Condition | None, RuntimeNode], ...],
    ) -> None:
        super().__init__(tree_id, node_id, name)
        self.tries = tries

    async def execute(self, ctx: ExecutionContext) -> Failure | None:
        last: tuple[RuntimeNode, Failure] | None = None
        for condition, node in self.tries:
            if condition is not None:
                try:
                    holds = holds_now(condition, ctx)
                    if holds is None:
                        holds = await condition.holds(ctx)
                    if not holds:
                        continue
                except ConditionError as error:
                    return self.fail(R.FAILURE_REASON_EXPRESSION_ERROR, error.message)
            failure = await node.run(ctx)
            if failure is None:
                return None
            last = (node, failure)
        if last is None:
            return self.fail(
                R.FAILURE_REASON_CHILD_FAILED, f"no try could run ({len(self.tries)} tries)"
            )
        failed = self.child_failed(last[0], last[1], "last try")
        return failed.passed_up(
            failed.reason, f"all {len(self.tries)} tries failed; {failed.message}"
        )


class Branch(RuntimeNode):
    """Instant (`run_now`) when its condition is a bare key or a literal and its children
    run inline: the condition is answered before SELECTED, without a coroutine, or the
    Branch goes through `run` (a value too big to read inline); it is never run inline
    inside another node (its condition may read what that node wrote)."""

    __slots__ = ("_answer", "else_node", "if_condition", "then_node")

    def __init__(
        self,
        tree_id: str,
        node_id: int,
        name: str,
        if_condition: Condition,
        then_node: RuntimeNode,
        else_node: RuntimeNode | None,
    ) -> None:
        super().__init__(tree_id, node_id, name)
        self.if_condition = if_condition
        self.then_node = then_node
        self.else_node = else_node
        # What run_now found the condition to be, for execute_now (an error: raised there).
        self._answer: bool | Exception = False
        self.instant = (
            type(if_condition) is CelCondition
            and if_condition.inline
            and inline_total(then_node, else_node) > 0
        )

    async def execute(self, ctx: ExecutionContext) -> Failure | None:
        replay = ctx.debugger.choice(self) if ctx.debugger is not None else None
        if replay is not None:  # a restart from a node of then or else (debugging.py)
            holds = replay is self.then_node
        else:
            try:
                answer = holds_now(self.if_condition, ctx)
                holds = await self.if_condition.holds(ctx) if answer is None else answer
            except ConditionError as error:
                return self.fail(R.FAILURE_REASON_EXPRESSION_ERROR, error.message)
        node = self.then_node if holds else self.else_node
        if node is None:
            return None
        failure = node.run_now(ctx)
        if failure is LATER:
            failure = await node.run(ctx)
        return (
            None
            if failure is None
            else self.child_failed(node, failure, "then" if holds else "else")
        )

    def run_now(self, ctx: ExecutionContext) -> Failure | Later | None:
        """RuntimeNode.run_now's checks, then the condition's answer now or LATER. Answered
        before SELECTED and RUNNING rather than after them, as `execute` does: nothing
        between the two can change what it reads (no await, and neither event writes)."""
        if (
            not self.instant
            or self.condition is not None
            or ctx.debugger is not None
            or ctx.suspend_requested
            or monotonic() > ctx.pace_deadline
        ):
            return LATER
        answer: bool | Exception | None
        try:
            answer = holds_now(self.if_condition, ctx)
        except Exception as error:  # a ConditionError, or a bug: raised in its place below
            answer = error
        if answer is None:
            return LATER
        self._answer = answer
        return self.run_inline(ctx)

    def execute_now(self, ctx: ExecutionContext) -> Failure | None:
        answer = self._answer
        self._answer = False  # holds nothing (an error's traceback) past this run
        if isinstance(answer, ConditionError):
            return self.fail(R.FAILURE_REASON_EXPRESSION_ERROR, answer.message)
        if isinstance(answer, Exception):
            raise answer  # run_inline fails the node with it, as run would have
        node = self.then_node if answer else self.else_node
        if node is None:
            return None
        failure = node.run_inline(ctx)
        return (
            None
            if failure is None
            else self.child_failed(node, failure, "then" if answer else "else")
        )


def build_selector(node: bt.Node, site: Site) -> RuntimeNode:
    branches = _guarded(
        site, node.selector.branches, "branches", "a Selector branch", condition_needed=True
    )
    # every branch has its condition: _guarded refused one without
    return Selector(*site.args, cast("tuple[tuple[Condition, RuntimeNode], ...]", branches))


def build_fallback(node: bt.Node, site: Site) -> RuntimeNode:
    tries = _guarded(site, node.fallback.tries, "tries", "a Fallback try", condition_needed=False)
    return Fallback(*site.args, tries)


def _guarded(
    site: Site,
    entries: Iterable[bt.SelectorNode.Branch | bt.FallbackNode.Try],
    field: str,
    what: str,
    *,
    condition_needed: bool,
) -> tuple[tuple[Condition | None, RuntimeNode], ...]:
    """(condition, node) of each of a Selector's branches or a Fallback's tries, in order,
    each checked where it stands (``field[i]``): the node is needed, the condition where
    ``condition_needed``; a condition compiles before its node is built."""
    built = []
    for i, entry in enumerate(entries):
        path = f"{site.here}.{field}[{i}]"
        if condition_needed and not entry.HasField("condition"):
            raise TreeError(f"{path}.condition", f"missing: {what} needs a condition")
        if not entry.HasField("node"):
            raise TreeError(f"{path}.node", f"missing: {what} needs a node")
        condition = (
            site.condition(entry.condition, f"{path}.condition")
            if entry.HasField("condition")
            else None
        )
        built.append((condition, site.child(entry.node, f"{path}.node")))
    return tuple(built)


def build_branch(node: bt.Node, site: Site) -> RuntimeNode:
    here, branch = site.here, node.branch
    if not branch.HasField("if"):
        raise TreeError(f"{here}.if", "missing: a Branch needs an if condition")
    if not branch.HasField("then"):
        raise TreeError(f"{here}.then", "missing: a Branch needs a then child")
    if_condition = site.condition(getattr(branch, "if"), f"{here}.if")
    return Branch(
        *site.args,
        if_condition,
        site.child(branch.then, f"{here}.then"),
        site.child(getattr(branch, "else"), f"{here}.else") if branch.HasField("else") else None,
    )

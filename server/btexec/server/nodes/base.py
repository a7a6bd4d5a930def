"""The lifecycle every node shares.

ACCEPTED (loaded) -> SELECTED (its parent picked it) -> EVALUATING_CONDITION
(only with a decorator condition; false -> FAILED with FAILED_CONDITION, and
the node never runs) -> RUNNING -> SUCCEEDED | FAILED. Cancellation shows
CANCELING -> CANCELED. A node run again (Loop, Retry) goes round again; each
transition is one event.

`run` returns None on success or a Failure; subclasses implement `execute`.
"""

from __future__ import annotations

import asyncio
import logging
from typing import TYPE_CHECKING, TypeAlias

from btexec.server.conditions import ConditionError
from btexec.server.failures import NO_REASON, Failure, Reason
from btexec.v1 import behavior_tree_pb2 as bt

if TYPE_CHECKING:
    from btexec.server.conditions import Condition
    from btexec.server.context import ExecutionContext
    from btexec.server.extended_status import EmitStatus

log = logging.getLogger(__name__)
S = bt.NodeState
R = bt.FailureReason
ACCEPTED = S.NODE_STATE_ACCEPTED
SELECTED = S.NODE_STATE_SELECTED
EVALUATING = S.NODE_STATE_EVALUATING_CONDITION
RUNNING = S.NODE_STATE_RUNNING
SUCCEEDED = S.NODE_STATE_SUCCEEDED
FAILED = S.NODE_STATE_FAILED
SUSPENDED = S.NODE_STATE_SUSPENDED
CANCELING = S.NODE_STATE_CANCELING
CANCELED = S.NODE_STATE_CANCELED
State: TypeAlias = bt.NodeState.ValueType
"""A node state: the proto enum's value type, so the wire message takes it as it is."""


class RuntimeNode:
    """A node of a loaded tree, with its current state."""

    __slots__ = (
        "condition",
        "failure_message",
        "failure_reason",
        "name",
        "node_id",
        "on_failure",
        "state",
        "tree_id",
    )

    def __init__(self, tree_id: str, node_id: int, name: str) -> None:
        self.tree_id = tree_id
        self.node_id = node_id
        self.name = name
        self.condition: Condition | None = None
        self.on_failure: EmitStatus | None = None  # decorators.on_failure (issue 13)
        self.state: State = ACCEPTED
        self.failure_reason: Reason = NO_REASON
        self.failure_message = ""

    def label(self) -> str:
        return f"'{self.name}' (id {self.node_id})" if self.name else f"id {self.node_id}"

    def reset(self) -> None:
        self.state = ACCEPTED
        self.failure_reason = NO_REASON
        self.failure_message = ""

    def transition(
        self, ctx: ExecutionContext, new: State, reason: Reason = NO_REASON, message: str = ""
    ) -> None:
        old = self.state
        self.state = new
        ctx.log.emit(
            ctx.execution, self.tree_id, self.node_id, self.name, old, new, reason, message
        )

    def fail(self, reason: Reason, message: str) -> Failure:
        """A failure that starts at this node."""
        return Failure(reason, message, self.tree_id, self.node_id, self.name, message, reason)

    async def run(self, ctx: ExecutionContext) -> Failure | None:
        outcome = await self._lifecycle(ctx)
        if ctx.debugger is not None:  # an AFTER breakpoint, before the parent goes on
            await ctx.debugger.finished(self, ctx)
        return outcome

    async def _lifecycle(self, ctx: ExecutionContext) -> Failure | None:
        await ctx.pace()  # before the suspend check: no await between it and SELECTED
        # `while`, not `if`: a node woken by a resume may find a new suspension already begun
        # by a sibling that woke first (a Parallel's Debug child); it joins that one.
        while ctx.suspend_requested:
            await ctx.hold()
        self.failure_reason = NO_REASON
        self.failure_message = ""
        self.transition(ctx, SELECTED)
        try:
            # BEFORE breakpoints, steps, disabled nodes (debugging.py)
            if ctx.debugger is not None and await ctx.debugger.selected(self, ctx):
                return ctx.debugger.skip(self, ctx)
            if self.condition is not None:
                self.transition(ctx, EVALUATING)
                try:
                    holds = await self.condition.holds(ctx)
                except ConditionError as error:
                    return self._finish(
                        ctx, self.fail(R.FAILURE_REASON_EXPRESSION_ERROR, error.message)
                    )
                if not holds:
                    failure = self.fail(
                        R.FAILURE_REASON_FAILED_CONDITION,
                        f"decorator condition {self.condition.describe()} is false",
                    )
                    return self._finish(ctx, failure)
            self.transition(ctx, RUNNING)
            outcome = await self.execute(ctx)
            if self.state == CANCELING:  # marked by CancelOperation before its cancel got here
                raise asyncio.CancelledError
            return self._finish(ctx, outcome)
        except asyncio.CancelledError:
            if self.state != CANCELING:
                self.transition(ctx, CANCELING)
            self.transition(ctx, CANCELED)
            raise
        except Exception as error:  # a bug or a bad value: this node fails, the rest goes on
            log.exception("node %s of %s crashed", self.label(), self.tree_id)
            failure = self.fail(R.FAILURE_REASON_UNSPECIFIED, f"internal error: {error!r}")
            return self._finish(ctx, failure)

    def _finish(self, ctx: ExecutionContext, failure: Failure | None) -> Failure | None:
        if failure is None:
            self.transition(ctx, SUCCEEDED)
        else:
            if self.on_failure is not None:  # writes the status before anyone sees FAILED
                failure = self.on_failure.emit(ctx, failure, self.label())
            self.failure_reason = failure.reason
            self.failure_message = failure.message
            self.transition(ctx, FAILED, failure.reason, failure.message)
        return failure

    def child_failed(self, child: RuntimeNode, failure: Failure, what: str = "child") -> Failure:
        """This node fails because a child did; the origin stays the child's."""
        return failure.passed_up(
            R.FAILURE_REASON_CHILD_FAILED,
            f"{what} {child.label()} failed: {failure.origin_message}",
        )

    async def execute(self, ctx: ExecutionContext) -> Failure | None:
        raise NotImplementedError

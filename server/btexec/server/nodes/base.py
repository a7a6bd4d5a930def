"""The lifecycle every node shares.

ACCEPTED (loaded) -> SELECTED (its parent picked it) -> EVALUATING_CONDITION
(only with a decorator condition; false -> FAILED with FAILED_CONDITION, and
the node never runs) -> RUNNING -> SUCCEEDED | FAILED. Cancellation shows
CANCELING -> CANCELED. A node run again (Loop, Retry) goes round again; each
transition is one event.

`run` returns None on success or a Failure; subclasses implement `execute`, and a node that
never waits (`instant`) `execute_now`, which `run_now` calls without a coroutine.

A node that never waits nor evaluates a condition, and whose whole run is at most
INLINE_RUNS_MAX node runs (`inline_runs`: literal Data, Remove, Fail, and a Sequence or
keyless max_times Loop of such nodes), also runs inline inside another instant node's run
(`run_inline`): no checks of its own, since nothing can change them within one synchronous
run, and no yield to the loop until the outermost one ends (at most INLINE_RUNS_MAX node
runs, well under a millisecond, past the 5 ms pace).
"""

from __future__ import annotations

import asyncio
import enum
import logging
import time
from typing import TYPE_CHECKING, Final, TypeAlias

from btexec.server.conditions import ConditionError, holds_now
from btexec.server.failures import NO_REASON, Failure, Reason
from btexec.v1 import behavior_tree_pb2 as bt

if TYPE_CHECKING:
    from btexec.server.conditions import Condition
    from btexec.server.context import ExecutionContext
    from btexec.server.extended_status import EmitStatus

log = logging.getLogger(__name__)
monotonic = time.monotonic  # the pace check (ExecutionContext.pace_deadline) of every node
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


class Later(enum.Enum):
    """run_now's answer 'this node must run through run()' (an enum so that `is LATER`
    narrows the type)."""

    LATER = enum.auto()


LATER: Final = Later.LATER

INLINE_RUNS_MAX = 64
"""The most node runs one inline run may make (`RuntimeNode.inline_runs`): bounds how long
an instant subtree keeps the loop past its pace (~5 us a node run)."""


class RuntimeNode:
    """A node of a loaded tree, with its current state."""

    __slots__ = (
        "condition",
        "failure_message",
        "failure_reason",
        "inline_runs",
        "instant",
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
        # Never waits: execute_now does all of execute (literal Data, Remove, Fail): run_now.
        self.instant = False
        # The node runs of one inline run of it (module docstring); 0: it cannot run inline.
        self.inline_runs = 0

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
        ctx.log.node_event(
            ctx.execution, self.tree_id, self.node_id, self.name, old, new, reason, message
        )

    def fail(self, reason: Reason, message: str) -> Failure:
        """A failure that starts at this node."""
        return Failure(reason, message, self.tree_id, self.node_id, self.name, message, reason)

    async def run(self, ctx: ExecutionContext) -> Failure | None:
        """The whole lifecycle in one coroutine: a node run is the executive's unit of work,
        and each further coroutine frame per node (a separate lifecycle, a pace() call that
        rarely yields) cost ~0.3 us of the ~7 us a node costs (bench/control_flow.py)."""
        # ctx.pace_due(), inlined; before the suspend check: no await between it and SELECTED
        if monotonic() > ctx.pace_deadline:
            await ctx.pace()
        # `while`, not `if`: a node woken by a resume may find a new suspension already begun
        # by a sibling that woke first (a Parallel's Debug child); it joins that one.
        while ctx.suspend_requested:
            await ctx.hold()
        self.failure_reason = NO_REASON
        self.failure_message = ""
        debugger = ctx.debugger  # BEFORE breakpoints, steps, disabled nodes (debugging.py)
        try:
            if debugger is None and self.condition is None:
                old = self.state  # SELECTED and RUNNING in one call: nothing is between them
                self.state = RUNNING
                ctx.log.node_started(ctx.execution, self.tree_id, self.node_id, self.name, old)
                outcome = await self.execute(ctx)
                if self.state == CANCELING:  # marked by CancelOperation before its cancel
                    raise asyncio.CancelledError
                outcome = self._finish(ctx, outcome)
            else:
                self.transition(ctx, SELECTED)
                if debugger is not None and await debugger.selected(self, ctx):
                    outcome = debugger.skip(self, ctx)
                else:
                    refusal = None
                    if self.condition is not None:
                        self.transition(ctx, EVALUATING)
                        refusal = await self._condition_refusal(self.condition, ctx)
                    if refusal is not None:
                        outcome = self._finish(ctx, refusal)
                    else:
                        self.transition(ctx, RUNNING)
                        outcome = await self.execute(ctx)
                        if self.state == CANCELING:  # marked by CancelOperation before its cancel
                            raise asyncio.CancelledError
                        outcome = self._finish(ctx, outcome)
        except asyncio.CancelledError:
            if self.state != CANCELING:
                self.transition(ctx, CANCELING)
            self.transition(ctx, CANCELED)
            raise
        except Exception as error:  # a bug or a bad value: this node fails, the rest goes on
            outcome = self._crashed(ctx, error)
        if ctx.debugger is not None:  # an AFTER breakpoint, before the parent goes on
            await ctx.debugger.finished(self, ctx)
        return outcome

    def run_now(self, ctx: ExecutionContext) -> Failure | Later | None:
        """The run of a node that never waits (`instant`), done without a coroutine; LATER
        when it must go through `run` instead: a node that can wait, a decorator
        condition, a debugger attached, a suspension requested, or the loop due a yield.
        Callers: `failure = child.run_now(ctx)`, then `await child.run(ctx)` on LATER.
        The same events, in the same order, as `run`."""
        if (
            not self.instant
            or self.condition is not None
            or ctx.debugger is not None
            or ctx.suspend_requested
            or monotonic() > ctx.pace_deadline  # ctx.pace_due()
        ):
            return LATER
        return self.run_inline(ctx)

    def run_inline(self, ctx: ExecutionContext) -> Failure | None:
        """`run_now` without its checks: an instant node's run once they passed, or a child
        of an inline run (`inline_runs`, which makes sure it needs none)."""
        self.failure_reason = NO_REASON
        self.failure_message = ""
        old = self.state
        self.state = RUNNING
        log, execution = ctx.log, ctx.execution
        log.node_started(execution, self.tree_id, self.node_id, self.name, old)
        try:
            failure = self.execute_now(ctx)
            if failure is not None:
                return self._finish(ctx, failure)
            old = self.state  # _finish's success, inlined: most runs end here
            self.state = SUCCEEDED
            log.node_event(execution, self.tree_id, self.node_id, self.name, old, SUCCEEDED)
            return None
        except Exception as error:  # a bug or a bad value: this node fails, the rest goes on
            return self._crashed(ctx, error)

    async def _condition_refusal(
        self, condition: Condition, ctx: ExecutionContext
    ) -> Failure | None:
        """Why the decorator condition stops this node (false, or an error), else None."""
        try:
            holds = holds_now(condition, ctx)
            if holds is None:
                holds = await condition.holds(ctx)
        except ConditionError as error:
            return self.fail(R.FAILURE_REASON_EXPRESSION_ERROR, error.message)
        if holds:
            return None
        return self.fail(
            R.FAILURE_REASON_FAILED_CONDITION,
            f"decorator condition {condition.describe()} is false",
        )

    def _crashed(self, ctx: ExecutionContext, error: Exception) -> Failure | None:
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
        """An instant node's execute is its execute_now; every other kind overrides this."""
        return self.execute_now(ctx)

    def execute_now(self, ctx: ExecutionContext) -> Failure | None:
        raise NotImplementedError


def runs_inline(node: RuntimeNode) -> int:
    """`node.inline_runs`, or 0 when a decorator condition must be evaluated first (set by
    the compiler after the node is built, before its parent is)."""
    return node.inline_runs if node.condition is None else 0


def inline_total(*children: RuntimeNode | None, times: int = 1) -> int:
    """The `inline_runs` of a node that runs each of `children` (None: absent) `times`
    times, inside its own run: 0 unless every child can run inline and the total is at most
    INLINE_RUNS_MAX."""
    total = 1
    for child in children:
        if child is not None:
            runs = runs_inline(child)
            if not runs:
                return 0
            total += times * runs
    return total if total <= INLINE_RUNS_MAX else 0

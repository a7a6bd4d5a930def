"""Retry and Loop: nodes that run a child more than once.

Retry: child succeeds -> succeeds. Child fails -> if tries are left
(max_tries 0 = unlimited) runs the recovery (a failing recovery fails the
Retry at once, RECOVERY_FAILED), waits its backoff, then runs the child again;
otherwise fails. Its 0-based counter is on the blackboard while the node runs
(0 during the first try and its recovery; the next try's number during the
wait) and is removed when the node ends.

The backoff (nodes/backoff.py): the wait after the n-th failed try is
initial_delay * multiplier^(n-1), at most max_delay. An unlimited Retry
(max_tries 0) without a backoff waits 0.1 s, doubling up to 10 s
(DEFAULT_UNLIMITED), so a child that always fails costs a few tries per
second, not hundreds of thousands of events; a limited Retry without one
tries again at once, as before. A wait emits no event; cancel ends it at
once, a suspension holds it.

Loop: before every iteration, the first too, evaluates `while`; false ends
the loop with success. `do` failing fails the loop. After `max_times`
successful iterations: success. Neither set: loops until `do` fails. Its
0-based counter is on the blackboard while the node runs, so `while` and
`do` both see the current iteration (0 first). Writing the counter from
outside moves the loop: the next iteration continues from the written value.
A Loop with for_each (one run of `do` per item of a list) is ForEachLoop, in
nodes/for_each.py.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from btexec.server.conditions import Condition, ConditionError, holds_now
from btexec.server.failures import Failure
from btexec.server.nodes.backoff import Backoff, BackoffError, backoff_of, wait
from btexec.server.nodes.base import LATER, RuntimeNode, inline_total
from btexec.server.nodes.building import Site, TreeError
from btexec.server.nodes.counter import Counter, first_count
from btexec.v1 import behavior_tree_pb2 as bt

if TYPE_CHECKING:
    from btexec.server.context import ExecutionContext

R = bt.FailureReason


class Retry(RuntimeNode):
    __slots__ = ("backoff", "child", "counter_key", "max_tries", "recovery")

    def __init__(
        self,
        tree_id: str,
        node_id: int,
        name: str,
        child: RuntimeNode,
        max_tries: int,
        recovery: RuntimeNode | None,
        counter_key: str,
        backoff: Backoff | None = None,
    ) -> None:
        super().__init__(tree_id, node_id, name)
        self.child = child
        self.max_tries = max_tries
        self.recovery = recovery
        self.counter_key = counter_key
        self.backoff = backoff

    async def execute(self, ctx: ExecutionContext) -> Failure | None:
        delays = self.backoff.delays() if self.backoff is not None else None
        with Counter(ctx.blackboard, self.counter_key, self, first_count(ctx, self)) as counter:
            while True:
                failure = await self.child.run(ctx)
                if failure is None:
                    return None
                tries = counter.read() + 1
                if self.max_tries and tries >= self.max_tries:
                    return repeat_failed(self, self.child, failure, f"{tries} tries failed;")
                if self.recovery is not None:
                    recovery_failure = await self.recovery.run(ctx)
                    if recovery_failure is not None:
                        failed = self.child_failed(self.recovery, recovery_failure, "recovery")
                        return failed.passed_up(R.FAILURE_REASON_RECOVERY_FAILED, failed.message)
                counter.write(tries)
                if delays is not None:
                    await wait(ctx, next(delays))


def repeat_failed(node: RuntimeNode, child: RuntimeNode, failure: Failure, lead: str) -> Failure:
    """`node` fails because one run of `child` did: the child's failure, passed up, its
    message led by which run it was (`lead`: "3 tries failed;", "iteration 2:")."""
    failed = node.child_failed(child, failure)
    return failed.passed_up(failed.reason, f"{lead} {failed.message}")


class CountedLoop(RuntimeNode):
    """What a while Loop and a for-each Loop (nodes/for_each.py) are made of: the `do` child
    run once per iteration and the key of the counter that numbers the iterations."""

    __slots__ = ("counter_key", "do")

    def __init__(
        self, tree_id: str, node_id: int, name: str, do: RuntimeNode, counter_key: str
    ) -> None:
        super().__init__(tree_id, node_id, name)
        self.do = do
        self.counter_key = counter_key


class Loop(CountedLoop):
    __slots__ = ("max_times", "while_condition")

    def __init__(
        self,
        tree_id: str,
        node_id: int,
        name: str,
        do: RuntimeNode,
        while_condition: Condition | None,
        max_times: int,
        counter_key: str,
    ) -> None:
        super().__init__(tree_id, node_id, name, do, counter_key)
        self.while_condition = while_condition
        self.max_times = max_times
        # Keyless (a written key could move it on without end), no while, max_times: a
        # bounded run of its `do` (nodes/base.py), inline when that is small enough.
        if not counter_key and while_condition is None and max_times > 0:
            self.inline_runs = inline_total(do, times=max_times)
            self.instant = self.inline_runs > 0

    async def execute(self, ctx: ExecutionContext) -> Failure | None:
        # Without a counter key the count is a local: no Counter (its enter, exit, read and
        # advance were five calls per iteration that did nothing else).
        counter = None
        iteration = first_count(ctx, self)
        if self.counter_key:
            counter = Counter(ctx.blackboard, self.counter_key, self, iteration)
            counter.__enter__()
        try:
            while True:
                if counter is not None:
                    iteration = counter.read()
                if self.max_times and iteration >= self.max_times:
                    return None
                if self.while_condition is not None:
                    try:
                        holds = holds_now(self.while_condition, ctx)
                        if holds is None:
                            holds = await self.while_condition.holds(ctx)
                    except ConditionError as error:
                        return self.fail(R.FAILURE_REASON_EXPRESSION_ERROR, error.message)
                    if not holds:
                        return None
                failure = self.do.run_now(ctx)
                if failure is LATER:
                    failure = await self.do.run(ctx)
                if failure is not None:
                    return repeat_failed(self, self.do, failure, f"iteration {iteration}:")
                if counter is not None:
                    counter.advance()
                else:
                    iteration += 1
        finally:
            if counter is not None:
                counter.__exit__(None, None, None)

    def execute_now(self, ctx: ExecutionContext) -> Failure | None:
        """An instant Loop's run (keyless, max_times, no while): `execute` without what
        it does not need."""
        iteration = first_count(ctx, self)
        while iteration < self.max_times:
            failure = self.do.run_inline(ctx)
            if failure is not None:
                return repeat_failed(self, self.do, failure, f"iteration {iteration}:")
            iteration += 1
        return None


def build_retry(node: bt.Node, site: Site) -> RuntimeNode:
    here, retry = site.here, node.retry
    if not retry.HasField("child"):
        raise TreeError(f"{here}.child", "missing: a Retry needs a child")
    try:
        backoff = backoff_of(retry)
    except BackoffError as error:
        raise TreeError(f"{here}.backoff.{error.field}", error.message) from None
    with site.counter(retry.retry_counter_key, f"{here}.retry_counter_key"):
        return Retry(
            *site.args,
            site.child(retry.child, f"{here}.child"),
            retry.max_tries,
            site.child(retry.recovery, f"{here}.recovery") if retry.HasField("recovery") else None,
            retry.retry_counter_key,
            backoff,
        )


def build_loop(node: bt.Node, site: Site) -> RuntimeNode:
    here, loop = site.here, node.loop
    if loop.HasField("for_each"):
        return site.for_each(loop)  # nodes/for_each.py: its checks need the blackboard types
    if not loop.HasField("do"):
        raise TreeError(f"{here}.do", "missing: a Loop needs a do child")
    with site.counter(loop.loop_counter_key, f"{here}.loop_counter_key"):
        while_condition = (
            site.condition(getattr(loop, "while"), f"{here}.while")
            if loop.HasField("while")
            else None
        )
        return Loop(
            *site.args,
            site.child(loop.do, f"{here}.do"),
            while_condition,
            loop.max_times,
            loop.loop_counter_key,
        )

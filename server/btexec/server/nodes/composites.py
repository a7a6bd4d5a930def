"""Sequence and Parallel.

Sequence: runs children in order; the first failing child fails the
Sequence and later children never run; succeeds when all succeed (empty:
succeeds).

Parallel: runs children concurrently; succeeds when all succeed. On a child
failure, CANCEL_SIBLINGS (the default) cancels the running siblings and
fails; WAIT_FOR_ALL lets them finish, then fails with the first failure.
"""

from __future__ import annotations

import asyncio
from collections import deque
from typing import TYPE_CHECKING

from btexec.server.failures import Failure
from btexec.server.nodes.base import LATER, RuntimeNode, inline_total
from btexec.server.nodes.building import Site, TreeError
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1.enums import known

if TYPE_CHECKING:
    from btexec.server.context import ExecutionContext

WAIT_FOR_ALL = bt.ParallelNode.FailurePolicy.FAILURE_POLICY_WAIT_FOR_ALL


class Sequence(RuntimeNode):
    __slots__ = ("nodes",)

    def __init__(
        self, tree_id: str, node_id: int, name: str, nodes: tuple[RuntimeNode, ...]
    ) -> None:
        super().__init__(tree_id, node_id, name)
        self.nodes = nodes
        self.inline_runs = inline_total(*nodes)  # a few instant children: run_now
        self.instant = self.inline_runs > 0

    async def execute(self, ctx: ExecutionContext) -> Failure | None:
        for child in self.nodes:
            failure = child.run_now(ctx)
            if failure is LATER:
                failure = await child.run(ctx)
            if failure is not None:
                return self.child_failed(child, failure)
        return None

    def execute_now(self, ctx: ExecutionContext) -> Failure | None:
        for child in self.nodes:
            failure = child.run_inline(ctx)
            if failure is not None:
                return self.child_failed(child, failure)
        return None


class Parallel(RuntimeNode):
    __slots__ = ("nodes", "wait_for_all")

    def __init__(
        self,
        tree_id: str,
        node_id: int,
        name: str,
        nodes: tuple[RuntimeNode, ...],
        policy: int,
    ) -> None:
        super().__init__(tree_id, node_id, name)
        self.nodes = nodes
        self.wait_for_all = policy == WAIT_FOR_ALL

    async def execute(self, ctx: ExecutionContext) -> Failure | None:
        """Every child as a task; each one's end is handed over once, by its own done
        callback. (asyncio.wait in a loop put a callback on every pending child and took
        it off again at each wake-up: quadratic in the children, and most of a 100-Task
        Parallel's loop work once the calls were cheap: bench/parallel_skills.py.)"""
        if not self.nodes:
            return None
        ended: deque[asyncio.Task[Failure | None]] = deque()
        woken = asyncio.Event()

        def end(task: asyncio.Task[Failure | None]) -> None:
            ended.append(task)
            woken.set()

        tasks: dict[asyncio.Task[Failure | None], RuntimeNode] = {}
        for child in self.nodes:
            task = asyncio.create_task(child.run(ctx))
            task.add_done_callback(end)
            tasks[task] = child
        pending = set(tasks)
        order = {task: index for index, task in enumerate(tasks)}
        first: tuple[RuntimeNode, Failure] | None = None
        try:
            while pending:
                await woken.wait()
                woken.clear()
                done = [task for task in ended if task in pending]
                ended.clear()
                pending.difference_update(done)
                for task in sorted(done, key=order.__getitem__):  # tree order, if several
                    failure = task.result()
                    if failure is not None and first is None:
                        first = (tasks[task], failure)
                if first is not None and not self.wait_for_all and pending:
                    await _cancel_all(pending)
                    pending = set()
        except BaseException:  # cancelled, or a bug: no child outlives its Parallel
            await _cancel_all(pending)
            raise
        if first is not None:
            return self.child_failed(first[0], first[1])
        return None


async def _cancel_all(tasks: set[asyncio.Task[Failure | None]]) -> None:
    for task in tasks:
        task.cancel()
    await asyncio.gather(*tasks, return_exceptions=True)


def build_sequence(node: bt.Node, site: Site) -> RuntimeNode:
    here = site.here
    children = node.sequence.children
    return Sequence(
        *site.args, tuple(site.child(c, f"{here}.children[{i}]") for i, c in enumerate(children))
    )


def build_parallel(node: bt.Node, site: Site) -> RuntimeNode:
    here, parallel = site.here, node.parallel
    policy = parallel.failure_policy
    if policy not in known(bt.ParallelNode.FailurePolicy):
        raise TreeError(f"{here}.failure_policy", f"unknown failure policy {policy}")
    children = tuple(
        site.child(c, f"{here}.children[{i}]") for i, c in enumerate(parallel.children)
    )
    return Parallel(*site.args, children, policy)

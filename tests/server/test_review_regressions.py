"""Regression tests for races and leaks found in review (each failed before its fix)."""

from __future__ import annotations

import asyncio
from collections.abc import Sequence

from btexec.server.budget import BudgetLimits
from btexec.server.events import EventRecord
from btexec.server.operations import OperationManager
from btexec.server.store.memory import MemoryStore
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

from .conftest import Harness
from .scripted import (
    ScriptedSkills,
    data_cel,
    debug,
    fail,
    loop,
    par,
    resolve,
    retry,
    seq,
    task,
    tree,
)

S = bt.NodeState
WAIT_FOR_ALL = bt.ParallelNode.FailurePolicy.FAILURE_POLICY_WAIT_FOR_ALL


async def _until(predicate: object, timeout: float = 5.0) -> None:
    async def wait() -> None:
        while not predicate():  # type: ignore[operator]
            await asyncio.sleep(0.001)

    await asyncio.wait_for(wait(), timeout)


async def _settle(turns: int = 200) -> None:
    """Let every step that is ready run: these tests do no I/O (scripted skills, a memory
    store written on the loop), so whatever could move moves within a few loop turns. No
    clock: a slow machine takes longer over the same turns."""
    for _ in range(turns):
        await asyncio.sleep(0)


async def test_an_endless_loop_of_data_nodes_still_lets_a_cancel_in(harness: Harness) -> None:
    # Without the event-rate budget, which would end this flood itself (test_budget.py).
    harness.manager.budget = BudgetLimits(max_events_per_second=0)
    op = harness.manager.create(tree(loop(data_cel("x", "1"))))
    harness.manager.start(op.id)
    # The loop runs (hundreds of events) and the event loop still serves this test.
    await _until(lambda: op.log.last_sequence > 500)
    harness.manager.cancel(op.id)
    await asyncio.wait_for(op.done.wait(), 5)
    assert op.state == ex.OPERATION_STATE_CANCELED


async def test_an_endless_retry_around_fail_still_lets_a_cancel_in(harness: Harness) -> None:
    op = harness.manager.create(tree(retry(fail("again"))))
    harness.manager.start(op.id)
    # A try has failed: the Retry is waiting (its default backoff) or trying again.
    await _until(lambda: any(e.new_state == S.NODE_STATE_FAILED for e in op.log.records))
    harness.manager.cancel(op.id)
    await asyncio.wait_for(op.done.wait(), 5)
    assert op.state == ex.OPERATION_STATE_CANCELED


async def test_cancel_right_after_start_ends_canceled(harness: Harness) -> None:
    op = harness.manager.create(tree(task("echo")))
    harness.manager.start(op.id)
    harness.manager.cancel(op.id)  # before the run task's first step
    await asyncio.wait_for(op.done.wait(), 5)
    assert op.state == ex.OPERATION_STATE_CANCELED
    assert op.log.records[-1].operation_state == ex.OPERATION_STATE_CANCELED


async def test_debug_holds_its_parallel_siblings_too(harness: Harness) -> None:
    root = par(
        debug(name="dbg"),
        seq(task("echo", text="1"), task("echo", text="2"), task("echo", text="3")),
    )
    op = harness.manager.create(tree(root))
    harness.manager.start(op.id)
    await _until(lambda: op.state == ex.OPERATION_STATE_SUSPENDED)
    held_at, calls = op.log.last_sequence, len(harness.skills.called("echo"))
    await _settle()  # anything not held would move now
    assert op.log.last_sequence == held_at and len(harness.skills.called("echo")) == calls
    assert calls < 3
    harness.manager.resume(op.id)
    await asyncio.wait_for(op.done.wait(), 5)
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert len(harness.skills.called("echo")) == 3


async def test_operation_stays_suspended_while_any_node_is_held(harness: Harness) -> None:
    inner = par(debug(name="a"), fail("cancels a", name="sibling"))
    root = par(inner, debug(name="b"), policy=WAIT_FOR_ALL)
    op = harness.manager.create(tree(root))
    harness.manager.start(op.id)
    await _until(
        lambda: any(
            n.name == "b" and n.state == S.NODE_STATE_SUSPENDED for n in op.compiled.nodes()
        )
    )
    await _settle()
    assert op.state == ex.OPERATION_STATE_SUSPENDED
    states = [e.operation_state for e in op.log.records if e.operation_state]
    assert states.count(ex.OPERATION_STATE_SUSPENDED) == 1
    harness.manager.resume(op.id)
    # "a" and its sibling waited at their node boundary; "a" wakes first and its Debug
    # suspends again, so the sibling selects nothing until the next resume.
    await _until(
        lambda: any(
            n.name == "a" and n.state == S.NODE_STATE_SUSPENDED for n in op.compiled.nodes()
        )
    )
    await _settle()
    assert op.state == ex.OPERATION_STATE_SUSPENDED
    assert not any(
        n.name == "sibling" and n.state != S.NODE_STATE_ACCEPTED for n in op.compiled.nodes()
    )
    harness.manager.resume(op.id)
    await asyncio.wait_for(op.done.wait(), 5)
    assert op.state == ex.OPERATION_STATE_FAILED


async def test_a_crashing_child_does_not_leave_parallel_siblings_running(
    harness: Harness,
) -> None:
    async def crash(params: dict[str, object]) -> dict[str, object]:
        raise RuntimeError("bug in a skill adapter")

    harness.skills.skills["crash"] = crash
    root = par(task("sleep", name="long", seconds=10), task("crash", name="bad"))
    op = harness.manager.create(tree(root))
    harness.manager.start(op.id)
    await asyncio.wait_for(op.done.wait(), 5)
    assert op.state == ex.OPERATION_STATE_FAILED
    assert harness.skills.cancelled == ["sleep"]
    assert op.failure is not None and "bug in a skill adapter" in op.failure.origin_message


async def test_deleting_an_accepted_operation_ends_its_watchers(harness: Harness) -> None:
    op = harness.manager.create(tree(task("echo")))
    seen: list[EventRecord] = []

    async def watch() -> None:
        async for event in op.log.follow(0):
            seen.append(event)

    watcher = asyncio.create_task(watch())
    await _settle()  # the watcher is following
    harness.manager.delete(op.id)
    await asyncio.wait_for(watcher, 2)
    assert seen == []


class OneBadBatch(MemoryStore):
    """Fails exactly the second event batch, as a transient disk error would."""

    def __init__(self) -> None:
        super().__init__()
        self.batches = 0

    def append_events(self, events: Sequence[EventRecord]) -> None:
        self.batches += 1
        if self.batches == 2:
            raise OSError("I/O error (injected)")
        super().append_events(events)


async def test_after_one_failed_batch_the_record_has_no_gap() -> None:
    store = OneBadBatch()
    manager = OperationManager(ScriptedSkills(), resolve, store)  # type: ignore[arg-type]
    try:
        op = manager.create(tree(seq(*[task("sleep", seconds=0.01) for _ in range(5)])))
        manager.start(op.id)
        await asyncio.wait_for(op.done.wait(), 5)
        await manager.writer.drain()
        stored = [e.sequence for e in store.events(op.id)]
        assert stored == list(range(1, len(stored) + 1))
        assert op.state == ex.OPERATION_STATE_FAILED
        assert op.log.committed_sequence == len(stored)
    finally:
        await manager.close()

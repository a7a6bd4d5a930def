"""The store writer commits the batches queued together in one append (group commit), and a
failing group costs only the failing operation its events.

A memory store subclass with `group_commit` set (a plain MemoryStore is written inline, on
the loop) holds the writer thread on its first batch, so the next ones queue up behind it.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Sequence

from btexec.server.events import EventRecord
from btexec.server.store.memory import MemoryStore
from btexec.server.store.writer import StoreWriter


def event(operation: str, sequence: int) -> EventRecord:
    return EventRecord(f"operations/{operation}", sequence, 1, "t", 1, "n", 0, 1, 0, "", 0)


class GatedStore(MemoryStore):
    group_commit = True

    def __init__(self) -> None:
        super().__init__()
        self.entered = threading.Event()
        self.gate = threading.Event()
        self.calls: list[list[str]] = []  # the operations of each append, in order
        self.failing = ""  # an append holding this operation's events fails

    def append_events(self, events: Sequence[EventRecord]) -> None:
        self.entered.set()
        assert self.gate.wait(10), "the test never opened the gate"
        operations = [e.operation.removeprefix("operations/") for e in events]
        self.calls.append(operations)
        if self.failing in operations:
            raise OSError("injected write error")
        super().append_events(events)


async def queued_behind_a_held_batch(
    store: GatedStore,
) -> tuple[StoreWriter, dict[str, int], list[str]]:
    """A writer held on operation a's first batch, with b, c and a's second queued."""
    errors: list[str] = []
    writer = StoreWriter(
        store, lambda operation, error: errors.append(operation.removeprefix("operations/"))
    )
    committed: dict[str, int] = {}

    def done(operation: str) -> object:
        return lambda sequence: committed.__setitem__(operation, sequence)

    writer.commit_events([event("a", 1)], done("a"))  # type: ignore[arg-type]
    assert await asyncio.to_thread(store.entered.wait, 10)
    writer.commit_events([event("b", 1), event("b", 2)], done("b"))  # type: ignore[arg-type]
    writer.commit_events([event("c", 1)], done("c"))  # type: ignore[arg-type]
    writer.commit_events([event("a", 2)], done("a"))  # type: ignore[arg-type]
    return writer, committed, errors


async def test_batches_queued_together_are_appended_in_one_call() -> None:
    store = GatedStore()
    writer, committed, errors = await queued_behind_a_held_batch(store)
    store.gate.set()
    await writer.drain()
    await asyncio.sleep(0)  # the done callbacks come on a later loop turn, like the drain's
    assert store.calls == [["a"], ["b", "b", "c", "a"]]
    assert committed == {"a": 2, "b": 2, "c": 1}
    assert errors == []
    assert [e.sequence for e in store.events("a")] == [1, 2]
    await writer.close()


async def test_a_failing_group_is_retried_one_by_one_and_only_the_failing_one_fails() -> None:
    store = GatedStore()
    store.failing = "c"
    writer, committed, errors = await queued_behind_a_held_batch(store)
    store.gate.set()
    await writer.drain()
    await asyncio.sleep(0)
    assert store.calls == [["a"], ["b", "b", "c", "a"], ["b", "b"], ["c"], ["a"]]
    assert committed == {"a": 2, "b": 2}  # c's batch was never committed
    assert errors == ["c"]
    assert store.events("c") == []
    await writer.close()


async def test_a_group_holds_one_batch_of_each_operation() -> None:
    store = GatedStore()
    errors: list[str] = []
    writer = StoreWriter(store, lambda operation, error: errors.append(operation))
    writer.commit_events([event("x", 1)], lambda sequence: None)
    assert await asyncio.to_thread(store.entered.wait, 10)
    for sequence in (2, 3, 4):
        writer.commit_events([event("x", sequence)], lambda sequence: None)
    store.gate.set()
    await writer.drain()
    assert store.calls == [["x"], ["x"], ["x"], ["x"]]  # as before: one batch a transaction
    await writer.close()


async def test_the_plain_memory_store_is_written_on_the_loop_in_order() -> None:
    store = MemoryStore()
    writer = StoreWriter(store)
    committed: list[int] = []
    writer.commit_events([event("m", 1)], committed.append)
    assert [e.sequence for e in store.events("m")] == [1]  # written already, no thread hop
    assert committed == []  # but told on a later loop turn, as from the thread
    writer.commit_events([event("m", 2)], committed.append)
    await writer.drain()
    assert committed == [1, 2]
    await writer.close()

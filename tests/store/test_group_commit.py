"""The store writer commits the batches queued together in one append (group commit), and a
failing group costs only the failing operation its events.

A memory store subclass with `group_commit` set (a plain MemoryStore is written inline, on
the loop) holds the writer thread on its first batch, so the next ones queue up behind it.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable, Mapping, Sequence

from btexec.server.events import EventRecord
from btexec.server.store.base import BlackboardSave, OperationRecord, Store
from btexec.server.store.memory import MemoryStore
from btexec.server.store.writer import StoreWriter
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.protobuf import any_pb2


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

    def save_operation(self, record: OperationRecord) -> None:
        self.calls.append([f"save {record.operation_id}"])
        if record.operation_id == self.failing:
            raise OSError("injected write error")
        super().save_operation(record)

    def save_blackboard(
        self, operation_id: str, execution: int, values: Mapping[str, any_pb2.Any]
    ) -> None:
        self.calls.append([f"board {operation_id}"])
        super().save_blackboard(operation_id, execution, values)

    def delete_operation(self, operation_id: str) -> None:
        self.calls.append([f"delete {operation_id}"])
        super().delete_operation(operation_id)

    def commit(self, events: Sequence[EventRecord], row: OperationRecord) -> None:
        self.commit_group([(events, row)])

    def commit_group(
        self,
        commits: Sequence[tuple[Sequence[EventRecord], OperationRecord | None]],
        created: Sequence[OperationRecord] = (),
        blackboards: Sequence[BlackboardSave] = (),
    ) -> None:
        """One call, all or nothing (as SQLite's one transaction)."""
        assert self.gate.wait(10), "the test never opened the gate"
        names = [f"save {record.operation_id}" for record in created]
        names += [
            batch[0].operation.removeprefix("operations/") + ("+row" if row else "")
            for batch, row in commits
        ]
        names += [f"board {save.operation_id}" for save in blackboards]
        self.calls.append(names)
        if any(name.split("+")[0].split(" ")[-1] == self.failing for name in names):
            raise OSError("injected write error")
        for record in created:
            MemoryStore.save_operation(self, record)
        for batch, row in commits:
            MemoryStore.append_events(self, batch)
            if row is not None:
                MemoryStore.save_operation(self, row)
        for save in blackboards:
            MemoryStore.save_blackboard(self, *save)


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


async def test_a_group_holds_every_queued_batch_of_one_operation_in_order() -> None:
    store = GatedStore()
    errors: list[str] = []
    writer = StoreWriter(store, lambda operation, error: errors.append(operation))
    writer.commit_events([event("x", 1)], lambda sequence: None)
    assert await asyncio.to_thread(store.entered.wait, 10)
    for sequence in (2, 3, 4):
        writer.commit_events([event("x", sequence)], lambda sequence: None)
    store.gate.set()
    await writer.drain()
    assert store.calls == [["x"], ["x", "x", "x"]]
    assert [e.sequence for e in store.events("x")] == [1, 2, 3, 4]
    assert errors == []
    await writer.close()


def row(operation: str, sequence: int) -> OperationRecord:
    return OperationRecord(
        operation, bt.BehaviorTree(), ex.OPERATION_STATE_RUNNING, 0.0, last_sequence=sequence
    )


async def test_rows_join_the_group_one_per_operation() -> None:
    """A batch with its row (a state change) is grouped too; a second row of an operation
    already in the group starts the next group, so each row meets its own batch."""
    store = GatedStore()
    errors: list[str] = []
    committed: list[tuple[str, int]] = []
    writer = StoreWriter(store, lambda operation, error: errors.append(operation))

    def done(operation: str) -> Callable[[int], None]:
        return lambda sequence: committed.append((operation, sequence))

    writer.commit_events([event("a", 1)], done("a"))
    assert await asyncio.to_thread(store.entered.wait, 10)
    writer.commit_events([event("a", 2)], done("a"), row("a", 2))
    writer.commit_events([event("b", 1)], done("b"), row("b", 1))
    writer.commit_events([event("a", 3)], done("a"))
    writer.commit_events([event("a", 4)], done("a"), row("a", 4))  # a's second row
    writer.commit_events([event("b", 2)], done("b"))
    store.gate.set()
    await writer.drain()
    await asyncio.sleep(0)
    assert store.calls == [["a"], ["a+row", "b+row", "a"], ["a+row", "b"]]
    assert committed == [("a", 1), ("a", 2), ("b", 1), ("a", 3), ("a", 4), ("b", 2)]
    assert errors == []
    assert [e.sequence for e in store.events("a")] == [1, 2, 3, 4]
    stored = store.get_operation("a")
    assert stored is not None and stored.last_sequence == 4
    await writer.close()


async def test_a_failing_group_with_rows_is_retried_one_by_one() -> None:
    store = GatedStore()
    store.failing = "b"
    errors: list[str] = []
    writer = StoreWriter(store, lambda operation, error: errors.append(operation))
    writer.commit_events([event("a", 1)], lambda sequence: None)
    assert await asyncio.to_thread(store.entered.wait, 10)
    writer.commit_events([event("a", 2)], lambda sequence: None, row("a", 2))
    writer.commit_events([event("b", 1)], lambda sequence: None, row("b", 1))
    writer.commit_events([event("b", 2)], lambda sequence: None)
    store.gate.set()
    await writer.drain()
    await asyncio.sleep(0)
    # the group fails on b; then a's batch with its row alone, b's first (fails), and b's
    # second is never tried (it would leave a gap)
    assert store.calls == [["a"], ["a+row", "b+row", "b"], ["a+row"], ["b+row"]]
    assert errors == ["operations/b"]
    assert [e.sequence for e in store.events("a")] == [1, 2]
    assert store.events("b") == []
    assert store.get_operation("b") is None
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


async def test_other_jobs_wait_behind_the_group_and_keep_their_order() -> None:
    """A job queued among the batches (a delete, a drain) does not cut the group: it runs
    once the group is committed, in its order. A created row queued before it joins the
    group (in its transaction, before any batch); a blackboard queued after it waits
    behind it, so a delete and a save of one operation keep their order."""
    store = GatedStore()
    writer = StoreWriter(store)
    writer.commit_events([event("a", 1)], lambda sequence: None)
    assert await asyncio.to_thread(store.entered.wait, 10)
    writer.commit_events([event("a", 2)], lambda sequence: None)
    writer.save_operation(row("n", 0))  # a created operation's row
    writer.call(Store.delete_operation, "gone")
    writer.save_blackboard("n", 1, {})
    writer.commit_events([event("b", 1)], lambda sequence: None)
    writer.commit_events([event("a", 3)], lambda sequence: None)
    store.gate.set()
    await writer.drain()
    assert store.calls == [["a"], ["save n", "a", "b", "a"], ["delete gone"], ["board n"]]
    assert [e.sequence for e in store.events("a")] == [1, 2, 3]
    assert store.get_operation("n") is not None
    await writer.close()


async def test_a_created_row_and_a_blackboard_share_the_groups_transaction() -> None:
    """An operation's created row, its first batch with the row of its state, and another
    one's blackboard are one call: the created row first, so the state row wins. Their
    done callbacks all come, once the call has returned."""
    store = GatedStore()
    writer = StoreWriter(store)
    saved: list[str] = []
    writer.commit_events([event("a", 1)], lambda sequence: None)
    assert await asyncio.to_thread(store.entered.wait, 10)
    writer.commit_events([event("c", 1)], lambda sequence: None, row("c", 1))
    writer.save_operation(row("d", 0), lambda: saved.append("d"))
    writer.save_blackboard("a", 1, {"k": any_pb2.Any(type_url="t/x", value=b"1")})
    writer.commit_events([event("d", 1)], lambda sequence: None, row("d", 1))
    store.gate.set()
    await writer.drain()
    await asyncio.sleep(0)
    assert store.calls == [["a"], ["save d", "c+row", "d+row", "board a"]]
    stored = store.get_operation("d")
    assert stored is not None and stored.last_sequence == 1  # the state row, not the created
    assert store.blackboard("a") == {"k": any_pb2.Any(type_url="t/x", value=b"1")}
    assert saved == ["d"]
    await writer.close()


async def test_a_failing_group_retries_its_created_rows_and_blackboards_one_by_one() -> None:
    store = GatedStore()
    store.failing = "f"
    errors: list[str] = []
    saved: list[str] = []
    writer = StoreWriter(store, lambda operation, error: errors.append(operation))
    writer.commit_events([event("a", 1)], lambda sequence: None)
    assert await asyncio.to_thread(store.entered.wait, 10)
    writer.save_operation(row("f", 0), lambda: saved.append("f"))  # fails
    writer.save_operation(row("g", 0), lambda: saved.append("g"))
    writer.save_blackboard("g", 1, {})
    store.gate.set()
    await writer.drain()
    await asyncio.sleep(0)
    assert store.calls == [
        ["a"],
        ["save f", "save g", "board g"],
        ["save f"],
        ["save g"],
        ["board g"],
    ]
    assert errors == ["operations/f"]
    assert saved == ["f", "g"]  # done is called after a failure too (after its report)
    assert store.get_operation("f") is None
    assert store.get_operation("g") is not None
    await writer.close()


async def test_a_job_of_an_operation_keeps_that_operations_later_batches_after_it() -> None:
    """An operation's own job (here its resume after a failure) stops its later batches
    from joining the group, so its writes stay in order; the other operations' batches
    still join."""
    store = GatedStore()
    writer = StoreWriter(store)
    writer.commit_events([event("a", 1)], lambda sequence: None)
    assert await asyncio.to_thread(store.entered.wait, 10)
    writer.commit_events([event("a", 2)], lambda sequence: None)
    writer.resume("operations/c")
    writer.commit_events([event("b", 1)], lambda sequence: None)
    writer.commit_events([event("c", 1)], lambda sequence: None, row("c", 1))  # after it
    writer.commit_events([event("b", 2)], lambda sequence: None)
    store.gate.set()
    await writer.drain()
    assert store.calls == [["a"], ["a", "b"], ["c+row", "b"]]
    stored = store.get_operation("c")
    assert stored is not None and stored.last_sequence == 1
    await writer.close()


async def test_a_barrier_lets_later_record_writes_join_and_runs_after_the_group() -> None:
    """`after` writes nothing: a created row queued behind it still joins the group, and
    its callback comes once the group (everything queued before it) is committed."""
    store = GatedStore()
    writer = StoreWriter(store)
    seen: list[list[list[str]]] = []
    writer.commit_events([event("a", 1)], lambda sequence: None)
    assert await asyncio.to_thread(store.entered.wait, 10)
    writer.commit_events([event("a", 2)], lambda sequence: None)
    writer.after(lambda: seen.append(list(store.calls)))
    writer.save_operation(row("n", 0))
    writer.commit_events([event("b", 1)], lambda sequence: None)
    store.gate.set()
    await writer.drain()
    assert store.calls == [["a"], ["save n", "a", "b"]]
    assert seen == [[["a"], ["save n", "a", "b"]]]
    await writer.close()

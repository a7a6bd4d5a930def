"""The writer commits SQLite event batches on the loop while its thread owes nothing they
must follow, and keeps every order otherwise (store/writer.py, SqliteStore.write_now).

A real SqliteStore in a temporary file, subclassed only to record which thread made each
write, and a job gated on the writer's thread to hold it busy."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable, Sequence
from pathlib import Path

from btexec.server.events import EventRecord
from btexec.server.store.base import OperationRecord
from btexec.server.store.sqlite import SqliteStore
from btexec.server.store.writer import HEAVY_BYTES, StoreWriter


def event(operation: str, sequence: int, value: bytes | None = None) -> EventRecord:
    return EventRecord(
        f"operations/{operation}", sequence, 1, "t", 1, "n", 0, 1, 0, "", 0, value=value
    )


class RecordingStore(SqliteStore):
    """Which thread appended which operations' batches, in order."""

    def __init__(self, path: Path) -> None:
        super().__init__(path)
        self.appends: list[tuple[str, list[str]]] = []

    def append_events(self, events: Sequence[EventRecord]) -> None:
        operations = sorted({e.operation.removeprefix("operations/") for e in events})
        self.appends.append((threading.current_thread().name, operations))
        super().append_events(events)


class Reports:
    """The writer's done reports, (operation, sequence), and a way to wait for them."""

    def __init__(self) -> None:
        self.seen: list[tuple[str, int]] = []
        self._changed = asyncio.Event()

    def into(self, operation: str) -> Callable[[int], None]:
        def done(sequence: int) -> None:
            self.seen.append((operation, sequence))
            self._changed.set()

        return done

    async def until(self, count: int) -> list[tuple[str, int]]:
        while len(self.seen) < count:
            self._changed.clear()
            await asyncio.wait_for(self._changed.wait(), 30)
        return self.seen


async def turns(count: int = 3) -> None:
    """Let the loop run a few turns (the writer commits at the end of one)."""
    for _ in range(count):
        await asyncio.sleep(0)


async def test_batches_of_one_turn_are_committed_together_on_the_loop(tmp_path: Path) -> None:
    store = RecordingStore(tmp_path / "record.db")
    writer = StoreWriter(store)
    reports = Reports()
    try:
        loop_thread = threading.current_thread().name
        writer.commit_events([event("a", 1), event("a", 2)], reports.into("a"))
        writer.commit_events([event("b", 1)], reports.into("b"))
        assert store.appends == []  # at the end of this turn, not now
        seen = await reports.until(2)
        assert store.appends == [(loop_thread, ["a", "b"])]  # one transaction, on the loop
        assert sorted(seen) == [("a", 2), ("b", 1)]
        assert [e.sequence for e in store.events("a")] == [1, 2]  # committed when told
    finally:
        await writer.close()


async def test_while_the_thread_holds_an_ordered_job_batches_queue_behind_it(
    tmp_path: Path,
) -> None:
    store = RecordingStore(tmp_path / "record.db")
    writer = StoreWriter(store)
    reports = Reports()
    gate, entered = threading.Event(), threading.Event()

    def held() -> None:
        entered.set()
        assert gate.wait(30), "the test never opened the gate"

    try:
        writer.run(held)  # a delete or a prune: every later write stays behind it
        writer.commit_events([event("a", 1)], reports.into("a"))
        assert await asyncio.to_thread(entered.wait, 30), "the gated job never started"
        await turns()  # the loop's turns end: the batch must not be written meanwhile
        assert store.appends == [] and reports.seen == []
        gate.set()
        assert await reports.until(1) == [("a", 1)]
        assert store.appends == [("store-writer", ["a"])]
        # Once the thread has reported back, the next batch is written on the loop again.
        writer.commit_events([event("a", 2)], reports.into("a"))
        await reports.until(2)
        assert store.appends[-1] == (threading.current_thread().name, ["a"])
    finally:
        gate.set()
        await writer.close()


async def test_an_operation_with_a_write_queued_waits_for_it_and_others_do_not(
    tmp_path: Path,
) -> None:
    store = RecordingStore(tmp_path / "record.db")
    writer = StoreWriter(store)
    reports = Reports()
    gate = threading.Event()
    saved = threading.Event()
    original = store.save_blackboard

    def held_save(operation_id: str, execution: int, values: object) -> None:
        assert gate.wait(30), "the test never opened the gate"
        original(operation_id, execution, values)
        saved.set()

    store.save_blackboard = held_save  # type: ignore[method-assign]
    try:
        writer.save_blackboard("a", 1, {})  # on the thread, held
        writer.commit_events([event("a", 1)], reports.into("a"))
        writer.commit_events([event("b", 1)], reports.into("b"))
        assert await reports.until(1) == [("b", 1)]  # a's batch is behind a's save
        assert store.appends == [(threading.current_thread().name, ["b"])]
        gate.set()
        await reports.until(2)
        assert saved.is_set() and store.appends[-1] == ("store-writer", ["a"])
    finally:
        gate.set()
        await writer.close()


async def test_a_held_write_lock_or_a_heavy_batch_goes_to_the_thread(tmp_path: Path) -> None:
    store = RecordingStore(tmp_path / "record.db")
    writer = StoreWriter(store)
    reports = Reports()
    try:
        taken, release = threading.Event(), threading.Event()

        def hold_lock() -> None:
            with store._write_lock:
                taken.set()
                release.wait(30)

        holder = threading.Thread(target=hold_lock)  # as the background thread takes it
        holder.start()
        assert taken.wait(30)
        writer.commit_events([event("a", 1)], reports.into("a"))
        await turns()  # the turn ends: write_now refuses, the thread waits for the lock
        assert all(thread == "store-writer" for thread, _ in store.appends)  # not the loop
        assert reports.seen == [] and store.events("a") == []  # nor committed meanwhile
        release.set()
        await asyncio.to_thread(holder.join)
        assert await reports.until(1) == [("a", 1)]
        assert store.appends == [("store-writer", ["a"])]

        big = event("c", 1, value=b"x" * (HEAVY_BYTES + 1))
        writer.commit_events([big], reports.into("c"))
        assert (await reports.until(2))[-1] == ("c", 1)
        assert store.appends[-1] == ("store-writer", ["c"])
    finally:
        await writer.close()


async def test_a_created_row_and_its_first_batch_are_written_on_the_loop(
    tmp_path: Path,
) -> None:
    from btexec.v1 import behavior_tree_pb2 as bt
    from btexec.v1 import executive_pb2 as ex

    store = RecordingStore(tmp_path / "record.db")
    writer = StoreWriter(store)
    reports = Reports()
    created = asyncio.Event()
    try:
        record = OperationRecord(
            operation_id="a",
            tree=bt.BehaviorTree(name="t", root=bt.Node(id=1, name="root")),
            state=ex.OPERATION_STATE_ACCEPTED,
        )
        writer.save_operation(record, created.set)
        writer.commit_events([event("a", 1)], reports.into("a"))
        await asyncio.wait_for(created.wait(), 30)
        assert await reports.until(1) == [("a", 1)]
        assert store.appends == [(threading.current_thread().name, ["a"])]
        assert store.get_operation("a") is not None
    finally:
        await writer.close()

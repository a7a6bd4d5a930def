"""The OperationManager writing through a durable store (SQLite and PostgreSQL), in
process: the record it leaves, a write error injected, and retention."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest
from btexec.server import operations
from btexec.server.operations import Operation, OperationManager, Retention
from btexec.server.store.sqlite import SqliteStore, StoreError
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

from tests.server.scripted import ScriptedSkills, resolve, seq, task
from tests.store.conftest import Backend

SUCCEEDED = ex.OPERATION_STATE_SUCCEEDED
FAILED = ex.OPERATION_STATE_FAILED
RUNNING = ex.OPERATION_STATE_RUNNING


def manager_on(
    path: Path | Backend, skills: ScriptedSkills, patched: bool = False, **kw: Any
) -> OperationManager:
    """`patched`: the test patches the store's methods, so its writes must stay in this
    process (an SQLite record's are otherwise in a writer process, writer_process.py)."""
    if isinstance(path, Path):
        store = SqliteStore(path, writer_process=not patched)
    else:
        store = path.open(writer_process=not patched)
    return OperationManager(skills, resolve, store, **kw)  # type: ignore[arg-type]


async def run(manager: OperationManager, root: Any) -> Operation:

    operation = manager.create(bt.BehaviorTree(name="t", root=root))
    manager.start(operation.id)
    await operation.done.wait()
    await manager.writer.drain()
    return operation


def two_echoes() -> Any:
    return seq(task("echo", key="first", text="one"), task("echo", key="second", text="two"))


async def test_the_record_matches_what_the_executive_held(durable: Backend) -> None:
    manager = manager_on(durable, ScriptedSkills())
    operation = await run(manager, two_echoes())
    assert operation.state == SUCCEEDED
    held = list(operation.log.records)
    board = operation.blackboard.snapshot()
    await manager.close()

    store = durable.open()
    try:
        got = store.get_operation(operation.id)
        assert got is not None and got.state == SUCCEEDED and got.execution == 1
        assert got.tree == operation.compiled.render()
        assert sorted(got.blackboard_keys) == ["first", "second"]
        assert store.events(operation.id) == held
        assert held[-1].operation_state == SUCCEEDED
        assert store.blackboard(operation.id) == board
    finally:
        store.close()


async def test_a_write_error_fails_the_operation_and_keeps_what_was_committed(
    tmp_path: Path,
) -> None:
    path = tmp_path / "record.db"
    skills = ScriptedSkills()

    async def block(params: dict[str, Any]) -> dict[str, Any]:
        await asyncio.Event().wait()  # until the executive cancels it
        return {}

    skills.skills["block"] = block
    manager = manager_on(path, skills)
    store = manager.store
    assert isinstance(store, SqliteStore)
    earlier = await run(manager, two_echoes())
    earlier_events = list(earlier.log.records)

    victim = manager.create(bt.BehaviorTree(name="t", root=seq(task("echo"), task("block"))))
    await manager.writer.drain()  # the writer is idle: the test may touch the file
    store.db.execute(
        # Any write holding an event past its first (the start's RUNNING) fails, however the
        # writer groups the batches: a group holding both fails, and its retry keeps the first.
        "CREATE TRIGGER full_disk BEFORE INSERT ON event_batches "
        f"WHEN NEW.operation_id = '{victim.id}' AND NEW.last_sequence > 1 "
        "BEGIN SELECT RAISE(ABORT, 'injected write error'); END"
    )
    manager.start(victim.id)
    await victim.done.wait()
    await manager.writer.drain()
    assert victim.state == FAILED
    assert skills.called("block")  # it was running when the write failed
    assert victim.failure is not None
    assert "the executive could not record the operation" in victim.failure.message
    assert "injected write error" in victim.failure.message
    committed = [e for e in victim.log.records if e.sequence <= victim.log.committed_sequence]
    store.db.execute("DROP TRIGGER full_disk")
    await manager.close()

    reopened = SqliteStore(path)
    try:
        assert reopened.events(earlier.id) == earlier_events
        assert reopened.blackboard(earlier.id) == earlier.blackboard.snapshot()
        kept = reopened.events(victim.id)
        assert kept == committed and len(kept) >= 1
        assert [e.sequence for e in kept] == list(range(1, len(kept) + 1))
        # Its end could not be recorded either: the row still says what its events say
        # (RUNNING, at the last committed event), and a restart ends it in the record.
        got = reopened.get_operation(victim.id)
        assert got is not None and got.state == RUNNING
        assert got.last_sequence == kept[-1].sequence
        assert reopened.recover_interrupted() == [victim.id]
        got = reopened.get_operation(victim.id)
        assert got is not None and got.state == FAILED
        assert got.failure is not None and got.failure.failure_message == "executive restarted"
        ended = reopened.events(victim.id)
        assert ended[:-1] == kept and ended[-1].operation_state == FAILED
        assert got.last_sequence == ended[-1].sequence
    finally:
        reopened.close()


async def test_after_a_transient_write_error_the_end_is_recorded_with_its_events(
    durable: Backend, monkeypatch: pytest.MonkeyPatch
) -> None:
    """One failed batch: its events are dropped, numbering goes on from the last commit, and
    the FAILED end reaches the record with its row (no gap, row and events agree).

    One batch per write: a failed group is retried batch by batch (test_group_commit.py),
    which would succeed this time, so the second write must be one batch to be the one lost."""
    monkeypatch.setattr(SqliteStore, "group_commit", False)
    manager = manager_on(durable, ScriptedSkills(), patched=True)
    store: Any = manager.store
    # The step that checks a commit's batches before they are written: SQLite's one-statement
    # group (sqlite.py) or the shared one (sql_store.py, PostgreSQL).
    step = "_checked_batches" if isinstance(store, SqliteStore) else "_new_batches"
    original = getattr(store, step)
    calls: list[int] = []

    def fail_the_second(*args: Any) -> Any:
        calls.append(1)
        if len(calls) == 2:
            raise StoreError("injected I/O error")
        return original(*args)

    monkeypatch.setattr(store, step, fail_the_second)
    operation = await run(manager, seq(*[task("sleep", seconds=0.01) for _ in range(4)]))
    assert len(calls) >= 3  # the end came after the failed batch
    assert operation.state == FAILED
    assert operation.failure is not None and "injected I/O error" in operation.failure.message
    await manager.close()

    reopened = durable.open()
    try:
        stored = reopened.events(operation.id)
        assert [e.sequence for e in stored] == list(range(1, len(stored) + 1))
        assert stored[-1].operation_state == FAILED
        got = reopened.get_operation(operation.id)
        assert got is not None and got.state == FAILED
        assert got.last_sequence == stored[-1].sequence
        assert got.failure is not None and "injected I/O error" in got.failure.failure_message
    finally:
        reopened.close()


async def test_retention_prunes_finished_operations_from_the_record_and_from_memory(
    durable: Backend,
) -> None:
    skills = ScriptedSkills()
    release = asyncio.Event()

    async def block(params: dict[str, Any]) -> dict[str, Any]:
        await release.wait()
        return {}

    skills.skills["block"] = block
    manager = manager_on(durable, skills, retention=Retention(keep_operations=2))

    running = manager.create(bt.BehaviorTree(name="t", root=task("block")))
    manager.start(running.id)
    finished = [await run(manager, two_echoes()) for _ in range(4)]
    await manager.writer.drain()
    await asyncio.sleep(0)  # the writer's "forget these" callback runs on the loop
    newest = [op.id for op in finished[-2:]]
    store = manager.store
    kept = [r.operation_id for r in store.list_operations()]
    # The running one is older than the limit but is never pruned; the newest two stay.
    assert kept == [running.id, *newest]
    assert set(manager.operations) == {running.id, *newest}
    assert store.events(finished[0].id) == []
    assert running.state == RUNNING
    release.set()
    await running.done.wait()
    await manager.close()


async def test_a_pruning_backlog_goes_a_batch_per_writer_job(
    durable: Backend, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Turning retention on over many old operations: small jobs, each behind what was queued."""
    monkeypatch.setattr(operations, "PRUNE_BATCH", 2)
    manager = manager_on(durable, ScriptedSkills(), patched=True)
    finished = [await run(manager, two_echoes()) for _ in range(6)]
    store: Any = manager.store
    calls: list[int] = []
    original = store.prune

    def counted(*args: Any) -> list[str]:
        removed = original(*args)
        calls.append(len(removed))
        return removed

    monkeypatch.setattr(store, "prune", counted)
    manager.retention = Retention(keep_operations=1)
    manager.prune()
    while not calls or calls[-1] == 2:
        await manager.writer.drain()
        await asyncio.sleep(0)
    # The thread counts the last prune before the loop has forgotten what it removed: one
    # more drain puts the loop past that job's report (scheduled before the drain's).
    await manager.writer.drain()
    assert calls == [2, 2, 1]
    assert [r.operation_id for r in store.list_operations()] == [finished[-1].id]
    assert set(manager.operations) == {finished[-1].id}
    await manager.close()


async def test_a_refused_created_row_fails_the_operation_and_the_record_agrees(
    tmp_path: Path,
) -> None:
    """Only the created row's write fails (a trigger refuses ACCEPTED rows): the run's later
    batches must not be recorded past it, or the record would say SUCCEEDED while the
    executive says FAILED (they did, before: its FAILED end was numbered from a stale
    commit and refused). The operation ends FAILED, in memory and in the record alike."""
    path = tmp_path / "record.db"
    manager = manager_on(path, ScriptedSkills())
    assert isinstance(manager.store, SqliteStore)
    manager.store.db.execute(
        "CREATE TRIGGER refuse_accepted BEFORE INSERT ON operations WHEN NEW.state = "
        f"{ex.OPERATION_STATE_ACCEPTED} BEGIN SELECT RAISE(ABORT, 'no room for it'); END"
    )
    operation = await run(manager, two_echoes())
    assert operation.state == FAILED
    assert operation.failure is not None and "no room for it" in operation.failure.message
    held = list(operation.log.records)
    await manager.close()

    store = SqliteStore(path)
    try:
        got = store.get_operation(operation.id)
        assert got is not None and got.state == FAILED
        assert store.events(operation.id) == held
        assert held[-1].operation_state == FAILED
    finally:
        store.close()

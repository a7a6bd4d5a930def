"""An SQLite record's writes run in a writer process of their own (writer_process.py).

Against the real OperationManager, the real SQLite file and the real writer process:
the record gets every write, the process ends with its executive (closed or killed),
a writer process that dies takes only the writes it had not answered with it (their
operations fail with the reason, the next writes go to a new one), and one that cannot
start makes every write fail with why, while the executive goes on answering.
"""

from __future__ import annotations

import asyncio
import os
import select
import signal
import sys
from pathlib import Path
from typing import Any

import pytest
from btexec.server.operations import Operation, OperationManager
from btexec.server.store import writer_process
from btexec.server.store.base import OperationRecord, TreeRecord
from btexec.server.store.errors import StoreError
from btexec.server.store.sqlite import SqliteStore
from btexec.server.store.writer_process import Trees, WriterProcess
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

from tests.server.scripted import ScriptedSkills, resolve, seq, task
from tests.support.processes import executive_argv, started

SUCCEEDED = ex.OPERATION_STATE_SUCCEEDED
FAILED = ex.OPERATION_STATE_FAILED


def writers_of(pid: int) -> list[int]:
    """The record writer processes `pid` started (from /proc, as an operator would see)."""
    found = []
    for thread in Path(f"/proc/{pid}/task").iterdir():
        for child in (thread / "children").read_text().split():
            command = Path(f"/proc/{child}/cmdline").read_bytes()
            if b"btexec.server.store.writer_child" in command:
                found.append(int(child))
    return found


def ended_within(pid: int, seconds: float) -> bool:
    """Whether process `pid` (not a child of ours) ends within `seconds`: waits on its
    pidfd, which becomes readable when it exits."""
    try:
        fd = os.pidfd_open(pid)
    except ProcessLookupError:
        return True
    try:
        readable, _, _ = select.select([fd], [], [], seconds)
        return bool(readable)
    finally:
        os.close(fd)


def echoes() -> bt.Node:
    return seq(task("echo", key="first", text="one"), task("echo", key="second", text="two"))


async def run(manager: OperationManager) -> Operation:
    operation = manager.create(bt.BehaviorTree(name="t", root=echoes()))
    manager.start(operation.id)
    await operation.done.wait()
    await manager.writer.drain()
    return operation


def process_of(manager: OperationManager) -> WriterProcess:
    writes: Any = manager.writer._writes
    assert isinstance(writes, WriterProcess)
    return writes


async def test_the_record_is_written_by_a_process_that_ends_with_the_writer(
    tmp_path: Path,
) -> None:
    path = tmp_path / "record.db"
    manager = OperationManager(ScriptedSkills(), resolve, SqliteStore(path))  # type: ignore[arg-type]
    [writer] = writers_of(os.getpid())
    operation = await run(manager)
    assert operation.state == SUCCEEDED
    held = list(operation.log.records)
    await manager.close()
    assert ended_within(writer, 10)
    assert writers_of(os.getpid()) == []
    store = SqliteStore(path)
    try:
        got = store.get_operation(operation.id)
        assert got is not None and got.state == SUCCEEDED
        assert got.last_sequence == held[-1].sequence
        assert store.events(operation.id) == held
    finally:
        store.close()


async def test_a_killed_writer_process_loses_only_what_it_had_not_answered(
    tmp_path: Path,
) -> None:
    """The writer is stopped, an operation's writes are sent to it, and it is killed: that
    operation fails, naming the writer process, and the record agrees with memory; the next
    operation's writes go to a new writer process and are all recorded."""
    path = tmp_path / "record.db"
    manager = OperationManager(ScriptedSkills(), resolve, SqliteStore(path))  # type: ignore[arg-type]
    first = await run(manager)
    writes = process_of(manager)
    old = writes._process.pid
    os.kill(old, signal.SIGSTOP)  # it can take no more writes, nor answer them
    lost = manager.create(bt.BehaviorTree(name="t", root=echoes()))
    manager.start(lost.id)
    while not writes._pending:  # until its writes are on their way to the stopped writer
        await asyncio.sleep(0)
    os.kill(old, signal.SIGKILL)
    await lost.done.wait()
    await manager.writer.drain()
    assert lost.state == FAILED
    assert lost.failure is not None
    assert "record writer process" in lost.failure.message
    assert "ended unexpectedly" in lost.failure.message
    assert writes._process.pid != old
    after = await run(manager)
    assert after.state == SUCCEEDED
    told = {op.id: list(op.log.records) for op in (first, lost, after)}
    await manager.close()
    store = SqliteStore(path)
    try:
        for ident, events in told.items():
            assert store.events(ident) == events, ident
        states = {ident: store.get_operation(ident) for ident in told}
        assert [None if row is None else row.state for row in states.values()] == [
            SUCCEEDED,
            FAILED,
            SUCCEEDED,
        ]
    finally:
        store.close()


async def test_a_writer_process_that_cannot_start_fails_every_write_with_why(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(
        writer_process, "COMMAND", (sys.executable, "-c", "import sys; sys.exit(3)")
    )
    manager = OperationManager(ScriptedSkills(), resolve, SqliteStore(tmp_path / "r.db"))  # type: ignore[arg-type]
    operation = await run(manager)  # the drain returns: barriers pass
    assert operation.state == FAILED
    assert operation.failure is not None
    assert "could not start (exit code 3)" in operation.failure.message
    with pytest.raises(StoreError, match="could not start"):
        await manager.save_tree(TreeRecord("t", bt.BehaviorTree(name="t"), 0.0))
    again = await run(manager)  # still answering, with the same reason
    assert again.state == FAILED
    await manager.close()


def test_a_killed_executive_takes_its_writer_process_with_it(tmp_path: Path) -> None:
    argv = executive_argv(extra=["--no-world"])
    argv[argv.index(":memory:")] = str(tmp_path / "record.db")
    with started(argv) as executive:
        [writer] = writers_of(executive.process.pid)
        executive.process.kill()
        executive.process.wait(10)
        assert ended_within(writer, 10)


def test_rows_travel_without_the_tree_both_ends_already_hold() -> None:
    """The executive passes the same tree object until a run ends: such a row is sent
    without it and rebuilt whole; a run's end and a delete make the next row carry it."""
    sender, receiver = Trees(), Trees()
    tree, final = bt.BehaviorTree(name="t"), bt.BehaviorTree(name="t", tree_id="states")
    rows = [
        OperationRecord("a", tree),
        OperationRecord("a", tree, ex.OPERATION_STATE_RUNNING, execution=1),
        OperationRecord("a", final, SUCCEEDED, execution=1, last_sequence=9),
        OperationRecord("a", final, ex.OPERATION_STATE_RUNNING, execution=2),
    ]
    sent = [sender.encode(row) for row in rows]
    assert [encoded is not None and encoded[1] is None for encoded in sent] == [
        False,
        True,
        False,
        False,  # after the end, the next run's first row carries its tree again
    ]
    assert [receiver.decode(encoded) for encoded in sent] == rows
    sender.called("delete_operation", ("a",))
    receiver.called("delete_operation", ("a",))
    again = OperationRecord("a", final, ex.OPERATION_STATE_RUNNING, execution=2)
    encoded = sender.encode(again)
    assert encoded is not None and encoded[1] is final
    assert receiver.decode(encoded) == again

"""What an operation's event log keeps in memory is bounded, and watchers still get it all.

Every kept EventRecord costs memory and time in every full garbage collection (on the
loop); logs used to keep up to 100,000 each, finished ones included (--keep-in-memory of
them). A running log keeps at most 2 x WINDOW, a finished one FINISHED_KEEP; the store
has the rest, and `follow` reads it from there.
"""

from __future__ import annotations

import asyncio

from btexec.server import events
from btexec.server.operations import OperationManager
from btexec.server.store.memory import MemoryStore
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

from .scripted import ScriptedSkills, data_cel, loop, resolve, seq, task, tree

ITERATIONS = 1_500  # about 3 x 2 x WINDOW events


async def _all(log: events.EventLog, after: int = 0) -> list[int]:
    async with asyncio.timeout(60):
        return [record.sequence async for record in log.follow(after)]


async def test_running_and_finished_logs_keep_a_bounded_window() -> None:
    store = MemoryStore()
    manager = OperationManager(ScriptedSkills(), resolve, store)  # type: ignore[arg-type]
    try:
        root = seq(loop(data_cel("x", "1"), max_times=ITERATIONS), task("sleep", seconds=60))
        operation = manager.create(tree(root))
        manager.start(operation.id)
        log = operation.log
        async with asyncio.timeout(60):  # the loop is done once the sleep runs
            async for record in log.follow(0):
                kept = len(log.records) - (log.last_sequence - log.committed_sequence)
                assert kept <= 2 * events.WINDOW, f"a running log kept {kept} committed events"
                if record.node_name == "sleep" and record.new_state == bt.NODE_STATE_RUNNING:
                    break
        running = len(log.records) - (log.last_sequence - log.committed_sequence)
        assert log.last_sequence > 4 * events.WINDOW
        assert running <= 2 * events.WINDOW
        manager.cancel(operation.id)
        await operation.done.wait()
        await log.wait_committed(log.last_sequence)
        assert operation.state == ex.OPERATION_STATE_CANCELED
        finished = len(log.records)
        print(f"{log.last_sequence} events; kept running {running}, finished {finished}")
        assert finished <= events.FINISHED_KEEP, f"a finished log kept {finished} events"
        total = log.last_sequence
        assert await _all(log) == list(range(1, total + 1))  # every event, from the store
        assert await _all(log, 2_000) == list(range(2_001, total + 1))
        stored = [record.sequence for record in store.events(operation.id)]
        assert stored == list(range(1, total + 1))
    finally:
        await manager.close()

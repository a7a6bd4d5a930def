"""When the record cannot be written, nothing pretends otherwise (DESIGN §8)."""

from __future__ import annotations

import asyncio
from collections.abc import Sequence

import pytest
from btexec.server.events import EventRecord, RecordBroken
from btexec.server.operations import OperationManager
from btexec.server.store.memory import MemoryStore
from btexec.v1 import executive_pb2 as ex

from .scripted import ScriptedSkills, resolve, seq, task, tree


class FlakyStore(MemoryStore):
    """A store whose event writes start failing on demand (an injected disk error)."""

    def __init__(self) -> None:
        super().__init__()
        self.broken = False

    def append_events(self, events: Sequence[EventRecord]) -> None:
        if self.broken:
            raise OSError("No space left on device (injected)")
        super().append_events(events)


async def test_a_failed_write_fails_the_run_and_ends_watch_streams() -> None:
    store = FlakyStore()
    skills = ScriptedSkills()
    manager = OperationManager(skills, resolve, store)  # type: ignore[arg-type]
    try:
        op = manager.create(tree(seq(task("sleep", seconds=0.05), task("sleep", seconds=5))))
        manager.start(op.id)
        seen: list[EventRecord] = []

        async def watch() -> None:
            async for event in op.log.follow(0):
                seen.append(event)

        watcher = asyncio.create_task(watch())
        while len(skills.calls) < 2:  # the second sleep is running
            await asyncio.sleep(0.01)
        store.broken = True
        op.blackboard.set_counter("poke", 1)
        manager.cancel(op.id)  # emits events, whose write fails
        with pytest.raises(RecordBroken, match="No space left on device"):
            await asyncio.wait_for(watcher, 5)
        await asyncio.wait_for(op.done.wait(), 5)
        assert op.state == ex.OPERATION_STATE_FAILED
        assert op.failure is not None and "could not record" in op.failure.message
        committed = store.events(op.id)
        assert [e.sequence for e in seen] == [e.sequence for e in committed]
        assert [e.sequence for e in committed] == list(range(1, len(committed) + 1))
    finally:
        await manager.close()

"""A long run does not keep every event in memory; watchers still get all of them."""

from __future__ import annotations

import pytest
from btexec.server import events
from btexec.server.events import EventRecord
from btexec.v1 import executive_pb2 as ex

from .conftest import Harness
from .scripted import data_cel, loop, seq, task, tree


async def test_old_events_are_dropped_from_memory_and_read_back_from_the_store(
    harness: Harness, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(events, "KEEP_IN_MEMORY", 20)
    root = seq(loop(seq(data_cel("x", "1"), task("sleep", seconds=0.001)), max_times=60))
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    total = op.log.last_sequence
    assert total > 300
    assert len(op.log.records) <= 2 * 20 + 30  # bounded, not every event of the run
    seen: list[EventRecord] = [event async for event in op.log.follow(0)]
    assert [e.sequence for e in seen] == list(range(1, total + 1))
    assert seen[-1].operation_state == ex.OPERATION_STATE_SUCCEEDED
    resumed = [event async for event in op.log.follow(100)]
    assert [e.sequence for e in resumed] == list(range(101, total + 1))

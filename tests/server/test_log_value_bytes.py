"""What an event log counts of its written values (events.py, VALUE_BYTES_KEPT): the values
of COUNTED_VALUE_BYTES or more, exactly, through writes, trims and a broken record; smaller
ones (counters, flags, numbers) count nothing, so their trims have nothing to recount."""

from __future__ import annotations

import random
from typing import Any

import pytest
from btexec.server import events as events_module
from btexec.server.events import COUNTED_VALUE_BYTES, EventLog, EventRecord
from btexec.v1 import behavior_tree_pb2 as bt


class Committing:
    """A recorder that commits each batch at once, keeping nothing."""

    log: EventLog

    def on_events(self, batch: list[EventRecord]) -> None:
        self.log.committed(batch[-1].sequence)

    def on_close(self) -> None:
        pass


async def _history(after: int) -> list[Any]:
    return []


def _counted(log: EventLog) -> int:
    return sum(
        len(r.value)
        for r in log.records
        if type(r.value) is bytes and len(r.value) >= COUNTED_VALUE_BYTES
    )


async def test_values_of_the_counted_size_are_counted_exactly(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(events_module, "WINDOW", 20)
    monkeypatch.setattr(events_module, "VALUE_BYTES_KEPT", 6_000)
    recorder = Committing()
    log = recorder.log = EventLog("operations/x", recorder, _history)
    log.reopen(1)
    chance = random.Random(5)
    sizes = [0, 2, COUNTED_VALUE_BYTES - 1, COUNTED_VALUE_BYTES, 1_000, 2_500]
    trims = 0
    for step in range(600):
        value: bytes | int | None = b"v" * chance.choice(sizes)
        if chance.random() < 0.1:
            value = chance.choice([None, 7])  # a removal, a counter
        log.emit_write("k", "url", value, 10)
        if chance.random() < 0.5:
            log.node_event(1, "t", 1, "n", bt.NODE_STATE_RUNNING, bt.NODE_STATE_SUCCEEDED)
        if step % 7 == 0:
            before = len(log.records)
            log._flush()  # committed at once: the log trims
            trims += len(log.records) < before
        if step == 400:
            log.break_record("the store failed")  # recounted from what is kept
        assert log.value_bytes == _counted(log)
    assert trims > 10


async def test_small_values_count_nothing() -> None:
    recorder = Committing()
    log = recorder.log = EventLog("operations/x", recorder, _history)
    log.reopen(1)
    for _ in range(5_000):
        log.emit_write("k", "url", b"\x08\x07", 4)
    log._flush()
    assert log.value_bytes == 0
    assert len(log.records) <= 2 * events_module.WINDOW

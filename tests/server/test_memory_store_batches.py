"""The memory store appends a batch at a time; what it keeps must be what appending the
same events one by one keeps: the longest tail within both bounds (count, value bytes),
never less than the newest event, per operation."""

from __future__ import annotations

import random

import pytest
from btexec.server.events import EventRecord
from btexec.server.store import memory
from btexec.server.store.memory import MemoryStore
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

MAX_EVENTS = 40
MAX_BYTES = 3_000


def _event(operation: str, sequence: int, value: bytes | int | None) -> EventRecord:
    key = "k" if value is not None else ""
    return EventRecord(
        f"operations/{operation}",
        sequence,
        1,
        "t",
        1,
        "n",
        bt.NODE_STATE_UNSPECIFIED,
        bt.NODE_STATE_UNSPECIFIED,
        bt.FAILURE_REASON_UNSPECIFIED,
        "",
        0,
        ex.OPERATION_STATE_UNSPECIFIED,
        key,
        "u",
        value,
    )


def _expected_tail(events: list[EventRecord]) -> list[int]:
    """The oracle: the longest suffix within both bounds, at least one event."""
    start = max(0, len(events) - MAX_EVENTS)
    while start < len(events) - 1 and (
        sum(len(e.value) for e in events[start:] if isinstance(e.value, bytes)) > MAX_BYTES
    ):
        start += 1
    return [e.sequence for e in events[start:]]


@pytest.mark.parametrize("seed", range(8))
def test_batches_keep_what_single_events_keep(monkeypatch: pytest.MonkeyPatch, seed: int) -> None:
    monkeypatch.setattr(memory, "MAX_EVENTS_PER_OPERATION", MAX_EVENTS)
    monkeypatch.setattr(memory, "MAX_VALUE_BYTES_PER_OPERATION", MAX_BYTES)
    chance = random.Random(seed)
    batched, single = MemoryStore(), MemoryStore()
    sent: dict[str, list[EventRecord]] = {"a": [], "b": []}
    for _ in range(60):
        size = chance.choice([1, 2, 5, 30, 90])  # some batches larger than the count bound
        mixed = chance.random() < 0.2  # a writer group: several operations in one call
        batch = []
        for _ in range(size):
            operation = chance.choice("ab") if mixed else "a"
            value = chance.choice([None, None, 7, b"x" * chance.choice([1, 200, 900, 3_500])])
            event = _event(operation, len(sent[operation]) + 1, value)
            sent[operation].append(event)
            batch.append(event)
        batched.append_events(batch)
        for event in batch:
            single.append_events([event])
    for operation, events in sent.items():
        if not events:
            continue
        expected = _expected_tail(events)
        assert [e.sequence for e in batched.events(operation)] == expected
        assert [e.sequence for e in single.events(operation)] == expected
        kept = batched.events(operation)
        assert kept == events[len(events) - len(kept) :]  # whole records, as appended

"""The memory store keeps events a batch at a time, by field (store/memory.py): few objects
for the garbage collector, none it keeps tracking, and written values it drops let go of
even while the rest of their batch is kept. (What it keeps, event for event, is
test_memory_store_batches.py's.)"""

from __future__ import annotations

import gc
from collections import deque
from collections.abc import Iterator

import pytest
from btexec.server.events import EventRecord
from btexec.server.store import memory
from btexec.server.store.memory import MemoryStore
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex


def _events(count: int, first: int = 1, value: bytes | None = None) -> list[EventRecord]:
    return [
        EventRecord(
            "operations/a",
            sequence,
            1,
            "t",
            sequence,
            "n",
            bt.NODE_STATE_RUNNING,
            bt.NODE_STATE_SUCCEEDED,
            bt.FAILURE_REASON_UNSPECIFIED,
            "",
            1_000 + sequence,
            ex.OPERATION_STATE_UNSPECIFIED,
            "k" if value is not None else "",
            "u" if value is not None else "",
            value,
        )
        for sequence in range(first, first + count)
    ]


def _kept_objects(store: MemoryStore) -> Iterator[object]:
    """Everything the store holds for its events, containers and values."""
    for kept in store._events.values():
        yield kept.batches
        for columns in kept.batches:
            yield columns
            for column in columns:
                yield column
                yield from column


def test_a_batch_is_a_few_objects_and_none_stays_tracked() -> None:
    store = MemoryStore()
    batches = [_events(1000, first=1 + 1000 * i) for i in range(5)]
    gc.collect()
    gc.disable()
    try:
        young = len(gc.get_objects(generation=0))
        for batch in batches:
            store.append_events(batch)
        added = len(gc.get_objects(generation=0)) - young
    finally:
        gc.enable()
    assert added < 100  # a copy per event made 5,000
    gc.collect()  # the columns are no longer tracked; a batch, seen before them, is at the next
    assert sum(gc.is_tracked(o) for o in _kept_objects(store)) <= 1 + len(batches)
    gc.collect()
    tracked = [o for o in _kept_objects(store) if gc.is_tracked(o)]
    assert [type(o) for o in tracked] == [deque]  # only the operation's deque of batches
    assert store.events("a", 4990)[0] == batches[4][990]  # read back whole, as appended


def test_values_dropped_from_a_kept_batch_are_let_go(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(memory, "MAX_VALUE_BYTES_PER_OPERATION", 10_000)
    store = MemoryStore()
    big = b"x" * 6_000
    store.append_events(_events(1, value=big) + _events(3, first=2))  # one batch: the big first
    store.append_events(_events(1, first=5, value=b"y" * 6_000))  # over: the big one goes
    assert [e.sequence for e in store.events("a")] == [2, 3, 4, 5]
    assert not any(o is big for o in _kept_objects(store))


def test_events_dropped_by_count_inside_a_batch_are_not_read(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(memory, "MAX_EVENTS_PER_OPERATION", 10)
    store = MemoryStore()
    store.append_events(_events(8))
    store.append_events(_events(5, first=9))  # 13: the first 3 go, the rest of their batch stays
    assert [e.sequence for e in store.events("a")] == list(range(4, 14))
    assert [e.sequence for e in store.events("a", 6)] == list(range(7, 14))
    assert [e.sequence for e in store.events("a", 11)] == [12, 13]
    assert store.events("a", 13) == []

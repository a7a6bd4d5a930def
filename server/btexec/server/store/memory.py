"""An in-memory store: the record lives as long as the process.

Its history is bounded: each operation keeps its last MAX_EVENTS_PER_OPERATION events, and
no more than MAX_VALUE_BYTES_PER_OPERATION of written blackboard values (older ones are
dropped, so a watcher reading from further back starts at the oldest one kept). A Loop that
runs for days, or a flood before its budget stops it, costs a bounded ~15 MB (plus at most
that much of values) per operation, never the process. The SQLite store keeps everything.
The audit keeps its last MAX_AUDIT_ENTRIES entries (a flood of refused calls costs a
bounded ~3 MB).

Events are kept a batch at a time, by field (`_Kept`): a batch is the tuple of its fields'
columns, each a plain tuple of one field of every event (`zip`), made in C. The garbage
collector stops tracking a plain tuple of plain values, while every EventRecord (a tuple
subclass) it keeps scanning adds ~0.5 us to each full collection (100,000 kept events held
the event loop 50 ms); and a batch is ~16 such tuples, not one per event: a copy per event
was an object per event for the young collections to see first (35,000 for a 10,000-node
run, half of its young collections: bench/control_flow.py).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Collection, Iterable, Iterator, Mapping, Sequence
from itertools import islice
from operator import itemgetter
from typing import Any, TypeAlias

from btexec.server.events import KEEP_IN_MEMORY, EventRecord
from btexec.server.store.base import AuditRecord, BlackboardSave, OperationRecord, TreeRecord
from btexec.v1.enums import OPERATION_ENDS
from google.protobuf import any_pb2

SEQUENCE = EventRecord._fields.index("sequence")
VALUE = EventRecord._fields.index("value")
_OPERATION = itemgetter(EventRecord._fields.index("operation"))
MAX_VALUE_BYTES_PER_OPERATION = 64 * 1024 * 1024
"""Bytes of written blackboard values kept per operation: past them the oldest events go too,
so a Loop writing large values keeps a bounded history however few its events."""
MAX_EVENTS_PER_OPERATION = 2 * KEEP_IN_MEMORY
"""Events kept per operation (100,000, ~150 bytes each): as many as an EventLog keeps in
memory before it drops the oldest half, so what a log has dropped is still here to read."""
MAX_AUDIT_ENTRIES = 10_000

Columns: TypeAlias = tuple[tuple[Any, ...], ...]
"""A batch of events by field: columns[f][i] is field f of its i-th event."""


class _Kept:
    """One operation's kept events: its batches as columns, oldest first, the first
    `offset` events of the oldest one dropped already (a drop inside a batch moves the
    offset rather than copying the rest, unless it frees written values: `_trim`)."""

    __slots__ = ("batches", "count", "offset", "value_bytes")

    def __init__(self) -> None:
        self.batches: deque[Columns] = deque()
        self.offset = 0
        self.count = 0  # events kept
        self.value_bytes = 0  # of the written values among them

    def rows(self, start: int) -> Iterator[tuple[Any, ...]]:
        """The kept events from the `start`-th on, as plain tuples."""
        offset = self.offset
        for columns in self.batches:
            length = len(columns[0]) - offset
            if start < length:
                yield from islice(zip(*columns, strict=True), offset + start, None)
                start = 0
            else:
                start -= length
            offset = 0


class MemoryStore:
    group_commit = False  # a batch appended under the lock costs no transaction to share

    def __init__(self) -> None:
        self._lock = threading.RLock()  # commit() holds it across its two writes
        self._operations: dict[str, OperationRecord] = {}
        self._events: dict[str, _Kept] = {}
        self._blackboards: dict[str, dict[str, any_pb2.Any]] = {}
        self._audit: deque[AuditRecord] = deque(maxlen=MAX_AUDIT_ENTRIES)
        self._audit_seq = 0
        self._trees: dict[str, TreeRecord] = {}

    def save_operation(self, record: OperationRecord) -> None:
        with self._lock:
            self._operations[record.operation_id] = record

    def append_events(self, events: Sequence[EventRecord]) -> None:
        """A batch at a time: the writer's batches each hold one operation's events (one
        log's), thousands of them when a tree runs without waiting, so the columns and the
        value accounting are made per batch, not per event (bench/control_flow.py)."""
        if not events:
            return
        with self._lock:
            names = set(map(_OPERATION, events))
            if len(names) == 1:
                self._append(names.pop(), events)
                return
            each: dict[str, list[EventRecord]] = {}  # a group of several operations' batches
            for event in events:
                each.setdefault(event.operation, []).append(event)
            for name, batch in each.items():
                self._append(name, batch)

    def _append(self, name: str, events: Sequence[EventRecord]) -> None:
        """Append one operation's events, within both of its bounds."""
        kept = self._events.get(name)
        if kept is None:
            kept = self._events[name] = _Kept()
        # Its columns stop being tracked at their first collection, it at its next one.
        columns = tuple(zip(*events, strict=True))
        kept.batches.append(columns)
        kept.count += len(events)
        kept.value_bytes += _value_bytes(columns[VALUE])
        if (
            kept.count > MAX_EVENTS_PER_OPERATION
            or kept.value_bytes > MAX_VALUE_BYTES_PER_OPERATION
        ):
            _trim(kept)

    def commit(self, events: Sequence[EventRecord], row: OperationRecord) -> None:
        """Events and the row of the state they hold, seen together (Store.commit)."""
        self.commit_group([(events, row)])

    def commit_group(
        self,
        commits: Sequence[tuple[Sequence[EventRecord], OperationRecord | None]],
        created: Sequence[OperationRecord] = (),
        blackboards: Sequence[BlackboardSave] = (),
    ) -> None:
        """Created rows, each batch and its row, then blackboards, in order, all under the
        lock (Store.commit_group)."""
        with self._lock:
            for record in created:
                self.save_operation(record)
            for events, row in commits:
                self.append_events(events)
                if row is not None:
                    self.save_operation(row)
            for save in blackboards:
                self.save_blackboard(*save)

    def save_blackboard(
        self, operation_id: str, execution: int, values: Mapping[str, any_pb2.Any]
    ) -> None:
        with self._lock:
            self._blackboards[operation_id] = dict(values)

    def get_operation(self, operation_id: str) -> OperationRecord | None:
        with self._lock:
            return self._operations.get(operation_id)

    def list_operations(
        self,
        states: Iterable[int] = (),
        limit: int = 100,
        after_id: str = "",
        creator: str | None = None,
    ) -> list[OperationRecord]:
        wanted = set(states)
        with self._lock:
            records = sorted(
                self._operations.values(), key=lambda r: (r.create_time, r.operation_id)
            )
        if after_id:
            ids = [r.operation_id for r in records]
            records = records[ids.index(after_id) + 1 :] if after_id in ids else []
        return [
            r
            for r in records
            if (not wanted or r.state in wanted) and (creator is None or r.creator == creator)
        ][:limit]

    def append_audit(self, entries: Sequence[AuditRecord]) -> None:
        with self._lock:
            for entry in entries:
                self._audit_seq += 1
                self._audit.append(entry._replace(seq=self._audit_seq))

    def audit_entries(
        self, principal: str = "", since: float = 0.0, limit: int = 100, after_seq: int = 0
    ) -> list[AuditRecord]:
        with self._lock:
            kept = list(self._audit)
        return [
            e
            for e in kept
            if e.seq > after_seq and (not principal or e.principal == principal) and e.time >= since
        ][:limit]

    def prune_audit(self, keep_seconds: float) -> None:
        if keep_seconds <= 0:
            return
        oldest = time.time() - keep_seconds
        with self._lock:
            while self._audit and self._audit[0].time < oldest:
                self._audit.popleft()

    def events(self, operation_id: str, after_sequence: int = 0) -> list[EventRecord]:
        name = f"operations/{operation_id}"
        with self._lock:
            kept = self._events.get(name)
            if kept is None or not kept.count:
                return []
            first = kept.batches[0][SEQUENCE][kept.offset]
            start = max(0, after_sequence - first + 1)  # sequences are contiguous
            return list(map(EventRecord._make, kept.rows(start)))

    def blackboard(self, operation_id: str) -> dict[str, any_pb2.Any]:
        with self._lock:
            return dict(self._blackboards.get(operation_id, {}))

    def delete_operation(self, operation_id: str) -> None:
        with self._lock:
            self._operations.pop(operation_id, None)
            self._events.pop(f"operations/{operation_id}", None)
            self._blackboards.pop(operation_id, None)

    def announce(self, address: str) -> None:
        """No fleet shares a memory store: nobody to tell."""

    def recover_interrupted(self) -> list[str]:
        """Nothing to recover: a new memory store starts empty, no earlier run in it."""
        return []

    def prune(
        self,
        keep_operations: int = 0,
        keep_seconds: float = 0.0,
        protect: Collection[str] = (),
        limit: int = 0,
    ) -> list[str]:
        """The retention limits, as SqliteStore.prune applies them, over the kept rows."""
        if keep_operations <= 0 and keep_seconds <= 0:
            return []
        with self._lock:
            newest = sorted(
                self._operations.values(),
                key=lambda r: (r.create_time, r.operation_id),
                reverse=True,
            )
            spared = {r.operation_id for r in newest[:keep_operations]}
            oldest = time.time() - keep_seconds
            doomed = [
                r.operation_id
                for r in reversed(newest)
                if r.state in OPERATION_ENDS
                and r.operation_id not in protect
                and (
                    (keep_operations > 0 and r.operation_id not in spared)
                    or (keep_seconds > 0 and r.end_time is not None and r.end_time < oldest)
                )
            ]
            if limit > 0:
                doomed = doomed[:limit]
            for operation_id in doomed:
                self.delete_operation(operation_id)
        return doomed

    def save_tree(self, record: TreeRecord) -> None:
        with self._lock:
            self._trees[record.tree_id] = record

    def delete_tree(self, tree_id: str) -> None:
        with self._lock:
            self._trees.pop(tree_id, None)

    def trees(self) -> list[TreeRecord]:
        with self._lock:
            return [self._trees[tree_id] for tree_id in sorted(self._trees)]

    def close(self) -> None:
        pass


def _size(value: Any) -> int:
    return len(value) if type(value) is bytes else 0


def _value_bytes(values: Iterable[Any]) -> int:
    return sum([len(v) for v in values if type(v) is bytes])


def _trim(kept: _Kept) -> None:
    """Drop the oldest events until both bounds hold, the newest one always kept: what
    appending them one by one to a bounded deque (the count) and dropping from its left
    while the values were over (the bytes) kept."""
    batches = kept.batches
    freed = False  # written values dropped from a batch still kept
    excess = kept.count - MAX_EVENTS_PER_OPERATION
    while excess > 0:
        columns, start = batches[0], kept.offset
        length = len(columns[0]) - start
        if length <= excess:  # the whole oldest batch goes
            batches.popleft()
            kept.offset = 0
            kept.value_bytes -= _value_bytes(islice(columns[VALUE], start, None))
            kept.count -= length
            excess -= length
        else:
            dropped = _value_bytes(islice(columns[VALUE], start, start + excess))
            kept.value_bytes -= dropped
            freed = freed or dropped > 0
            kept.offset = start + excess
            kept.count -= excess
            excess = 0
    while kept.value_bytes > MAX_VALUE_BYTES_PER_OPERATION and kept.count > 1:
        columns, start = batches[0], kept.offset
        size = _size(columns[VALUE][start])
        kept.value_bytes -= size
        kept.count -= 1
        if start + 1 == len(columns[0]):
            batches.popleft()
            kept.offset = 0
        else:
            kept.offset = start + 1
            freed = freed or size > 0
    if freed and kept.offset:  # let the dropped values go: the rest of the batch, copied
        start = kept.offset
        batches[0] = tuple(column[start:] for column in batches[0])
        kept.offset = 0

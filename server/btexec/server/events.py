"""The one event seam: every state change of a node or an operation, every blackboard write.

Nodes emit `EventRecord`s (plain tuples: cheap on the hot path). Each
operation's `EventLog` numbers them and shows them, a batch at a time, to its
subscribers: peers behind one small interface (`EventSubscriber`, like BT.CPP's
StatusChangeLogger). Its recorder (the store writer's, store/writer.py) sees each
batch first and says when it is committed; only then do the other subscribers (the
watchers' `LiveEdge`, anything added with `subscribe`) see it, so a client is never
shown an event that is not committed. Protobuf messages are built only for a reader
(`to_proto`), never while the tree runs.
"""

from __future__ import annotations

import asyncio
import itertools
import operator
import sys
import time
from collections.abc import AsyncIterator, Awaitable, Callable, Iterable, Iterator
from typing import TYPE_CHECKING, NamedTuple, Protocol

from btexec.v1 import behavior_tree_pb2, executive_pb2
from btexec.v1.enums import OPERATION_ENDS
from google.protobuf import wrappers_pb2

if TYPE_CHECKING:
    from btexec.server.budget import EventBudget

NodeState = behavior_tree_pb2.NodeState
OperationState = executive_pb2.OperationState


class EventRecord(NamedTuple):
    """One state change; node fields are empty on operation-level events."""

    operation: str
    sequence: int
    execution: int
    tree_id: str
    node_id: int
    node_name: str
    old_state: NodeState.ValueType
    new_state: NodeState.ValueType
    failure_reason: behavior_tree_pb2.FailureReason.ValueType
    failure_message: str
    time_ns: int
    operation_state: OperationState.ValueType = executive_pb2.OPERATION_STATE_UNSPECIFIED
    # A blackboard write (write_event): the key; its value's type_url ("" when deleted);
    # the serialized value (bytes), a counter (an int: an Int64Value), or None (deleted).
    key: str = ""
    type_url: str = ""
    value: bytes | int | None = None


WRITE_FIELDS = 3
"""The fields a blackboard write adds; a record written before them has the others only."""
INT64_TYPE_URL = "type.googleapis.com/google.protobuf.Int64Value"
NEVER = sys.maxsize
"""A sequence, or a count of bytes, never reached: no budget to charge."""


def is_write(record: EventRecord) -> bool:
    """A blackboard write rather than a state change."""
    return bool(record.key)


_new_record = tuple.__new__  # skips NamedTuple's Python-level __new__ on the hot path
_time_ns = time.time_ns  # one global lookup per event instead of a module attribute too
SELECTED = behavior_tree_pb2.NODE_STATE_SELECTED
RUNNING = behavior_tree_pb2.NODE_STATE_RUNNING
NO_REASON = behavior_tree_pb2.FAILURE_REASON_UNSPECIFIED


def to_proto(record: EventRecord) -> executive_pb2.NodeStateEvent:
    """The wire form of a record."""
    event = executive_pb2.NodeStateEvent(
        operation=record.operation,
        sequence=record.sequence,
        execution=record.execution,
        tree_id=record.tree_id,
        node_id=record.node_id,
        node_name=record.node_name,
        old_state=record.old_state,
        new_state=record.new_state,
        failure_reason=record.failure_reason,
        failure_message=record.failure_message,
        operation_state=record.operation_state,
    )
    # The fields set directly: Timestamp.FromNanoseconds is Python-level protobuf code, and
    # took ~70% of this function (to_proto 8.8 -> 2.5 us per event; every watched event).
    stamp, nanoseconds = event.time, record.time_ns
    stamp.seconds, stamp.nanos = divmod(nanoseconds, 1_000_000_000)
    if record.key:
        write = event.blackboard
        write.key = record.key
        value = record.value
        if value is None:
            write.deleted = True
        elif isinstance(value, int):
            write.value.Pack(wrappers_pb2.Int64Value(value=value))
        else:
            write.value.type_url = record.type_url
            write.value.value = value
    return event


def from_proto(event: executive_pb2.NodeStateEvent) -> EventRecord:
    return EventRecord(
        event.operation,
        event.sequence,
        event.execution,
        event.tree_id,
        event.node_id,
        event.node_name,
        event.old_state,
        event.new_state,
        event.failure_reason,
        event.failure_message,
        event.time.seconds * 1_000_000_000 + event.time.nanos,
        event.operation_state,
        *_write_fields(event),
    )


def _write_fields(event: executive_pb2.NodeStateEvent) -> tuple[str, str, bytes | None]:
    if not event.HasField("blackboard"):
        return "", "", None
    write = event.blackboard
    if write.deleted:
        return write.key, "", None
    return write.key, write.value.type_url, write.value.value


BATCH_VALUE_BYTES = 1024 * 1024
"""Written-value bytes past which a WatchOperationBatches message is split: gRPC clients
refuse messages over 4 MB by default, and a Loop writing 1 MB images would otherwise put
hundreds of them in one message. A single larger event still goes alone."""


def message_sized(records: list[EventRecord]) -> Iterator[list[EventRecord]]:
    """`records` in consecutive parts of at most BATCH_VALUE_BYTES written values each (all
    of them in one part, the common case, without copying)."""
    if not any(type(r.value) is bytes for r in records):
        yield records
        return
    part: list[EventRecord] = []
    size = 0
    for record in records:
        value = record.value
        length = len(value) if type(value) is bytes else 0
        if part and size + length > BATCH_VALUE_BYTES:
            yield part
            part, size = [], 0
        part.append(record)
        size += length
    if part:
        yield part


class RecordBroken(Exception):
    """The operation's events after the last committed one could not be recorded."""


class EventSubscriber(Protocol):
    """A peer shown an operation's events: the recorder, the watchers' live edge, a test.

    Called on the event loop, in sequence order, each batch once; a subscriber must not
    block (the store writer hands its batches to its own thread) nor modify the batch (all
    subscribers get the same list). A log's recorder gets each batch as it is flushed and
    acknowledges it with `EventLog.committed`; every other subscriber gets a batch only
    once it is committed.
    """

    def on_events(self, batch: list[EventRecord]) -> None:
        """The next events (consecutive sequences, after those of the previous call)."""

    def on_close(self) -> None:
        """No events follow until the log is reopened: an execution's end is committed, or
        the operation was deleted."""


class LiveEdge:
    """The watchers' subscription: one wake-up shared by every follower of a log
    (follow_batches, and answers waiting for a commit), set once per committed batch
    rather than once per watcher; followers read the events from the log itself.

    Each waiter gets a future of the loop the edge first ran on, not an asyncio.Event's:
    Event.wait looks the running loop up each time, and in Python 3.11 that lookup makes a
    getpid() system call, which took 3.6% of the loop under the 30 x 10 load (py-spy
    --native, bench/load.py)."""

    __slots__ = ("_loop", "_waiters")

    def __init__(self) -> None:
        self._loop: asyncio.AbstractEventLoop | None = None
        self._waiters: list[asyncio.Future[None]] = []

    def on_events(self, batch: list[EventRecord]) -> None:
        self.wake()

    def on_close(self) -> None:
        self.wake()

    def wake(self) -> None:
        """Wake whoever waits now (those that wait later wait for the next wake)."""
        waiters, self._waiters = self._waiters, []
        for waiter in waiters:
            if not waiter.done():  # a cancelled waiter is done
                waiter.set_result(None)

    async def wait(self) -> None:
        loop = self._loop
        if loop is None or loop.is_closed():
            loop = self._loop = asyncio.get_running_loop()
        waiters = self._waiters
        if len(waiters) >= MAX_IDLE_WAITERS:  # cancelled ones, with no wake since
            waiters[:] = [waiter for waiter in waiters if not waiter.done()]
        waiter = loop.create_future()
        waiters.append(waiter)
        await waiter


MAX_IDLE_WAITERS = 64
"""Waiters a LiveEdge holds before it drops those cancelled since its last wake (watchers
that left an idle operation); a wake drops them all."""


History = Callable[[int], Awaitable[list[EventRecord]]]
"""Committed events after a sequence, read back from the store."""

KEEP_IN_MEMORY = 50_000
"""The most committed events a log keeps in memory (WINDOW is the default); older ones are read
back from the store, so a long run (a Loop for hours) does not grow the executive without
bound. The memory store keeps twice as many per operation (memory.py)."""
WINDOW = 1_000
"""Committed events a running log keeps in memory (up to twice as many before it drops the
oldest). Each kept EventRecord costs ~200 bytes and, as a tuple subclass the collector never
stops tracking, ~0.5 us of every full garbage collection (on the loop): 100,000 kept events
held the loop 50 ms. Watchers at the live edge read from memory; those further behind read
the store, once, in one piece."""
VALUE_BYTES_KEPT = 16 * 1024 * 1024
"""Bytes of written values (blackboard write events) a log keeps in memory: past them it keeps
only its last committed event, so a Loop writing 1 MB images holds 16 MB, not WINDOW of them.
Only values of COUNTED_VALUE_BYTES or more count."""
COUNTED_VALUE_BYTES = 256
"""The smallest written value VALUE_BYTES_KEPT counts. Smaller ones are bounded by the count
of events kept (2 x WINDOW committed ones hold at most 512 KB of them), and a log whose values
are all small (counters, flags, numbers) then has none to count: its trims skip the pass over
every event they drop (~0.1 us a node of bench/control_flow.py)."""
FINISHED_KEEP = 100
"""Committed events a finished log keeps (its last ones); watchers read the rest from the
store. --keep-in-memory finished operations are held, each with its log."""
WIRE_KEPT = 64
"""Wire forms (NodeStateEvent messages) a log keeps for its latest events (up to twice as
many), shared by every watcher at the live edge: 10 watchers of one operation cost one
to_proto per event, not ten (bench/load.py). Bounded because each message is an object the
collector tracks and costs ~1 KB (at 256, 30 running and 100 kept operations held ~20 MB
more); a watcher further behind builds its own."""
BATCHES_KEPT = 8
"""WatchOperationBatches messages a log keeps for its watchers to share (wire_batch)."""
MAX_BATCH_EVENTS = 1000
"""The most events in one WatchOperationBatches message (executive.proto)."""


class _Forgotten:
    """The recorder of a log whose operation was forgotten (or not yet given one):
    nothing is recorded."""

    __slots__ = ()

    def on_events(self, batch: list[EventRecord]) -> None:
        pass

    def on_close(self) -> None:
        pass


_FORGOTTEN = _Forgotten()


_VALUE = operator.itemgetter(EventRecord._fields.index("value"))


def _value_bytes(records: Iterable[EventRecord]) -> int:
    """Bytes of the written values that count (COUNTED_VALUE_BYTES) among these events (a
    list and an itemgetter: half the time of a generator over the attribute)."""
    counted = COUNTED_VALUE_BYTES
    return sum([len(v) for v in map(_VALUE, records) if type(v) is bytes and len(v) >= counted])


class EventLog:
    """The numbered events of one operation, published once committed."""

    def __init__(
        self,
        operation: str,
        recorder: EventSubscriber = _FORGOTTEN,
        history: History | None = None,
    ) -> None:
        self.operation = operation
        self.recorder = recorder  # sees batches first; acknowledges them with committed()
        self.live = LiveEdge()  # the watchers' wake-up, always the first of the others
        self._subscribers: list[EventSubscriber] = [self.live]
        self._history = history  # without one, nothing is ever dropped from memory
        self._execution_starts: dict[int, int] = {}  # execution -> sequence before its first
        self.records: list[EventRecord] = []
        self.last_sequence = 0
        self.committed_sequence = 0
        # The last sequence handed to the recorder: the events after it (the tail of
        # `records`, which never drops an uncommitted one) are the next batch. A second
        # list of them cost an append per event.
        self._flushed_sequence = 0
        self._flush_scheduled = False
        self._loop = asyncio.get_running_loop()
        self.closed = False  # True when no more events will come (terminal state committed)
        self._terminal_sequence = 0
        self.broken = ""  # why events stopped being committed, if they did
        self._budget: EventBudget | None = None  # this execution's (budget.py), set at start
        # The budget is charged in bulk (`_charge`), not once per event: the events since the
        # last charge are the sequences after `_charged`, and the bytes they add to their
        # EVENT_RECORD_BYTES each (failure messages, written keys and values) are `_extra`.
        # A charge is due at the event numbered `_charge_at` or once `_extra` passes
        # `_extra_room` (EventBudget.room): the very event at which a charge per event would
        # first have found a limit to check, so a budget runs out where it always did. An
        # event without a message costs one comparison (a call per event was ~0.3 us of a
        # node's ~5, bench/control_flow.py).
        self._charged = 0
        self._extra = 0
        self._charge_at = NEVER
        self._extra_room = NEVER
        self.execution = 0  # the current execution (reopen), which blackboard writes name
        self.value_bytes = 0  # of the written values in self.records that count (_value_bytes)
        self._wire: dict[int, executive_pb2.NodeStateEvent] = {}  # sequence -> (WIRE_KEPT)
        self._batches: dict[tuple[int, int], executive_pb2.NodeStateEventBatch] = {}

    def emit(
        self,
        execution: int,
        tree_id: str,
        node_id: int,
        node_name: str,
        old_state: NodeState.ValueType,
        new_state: NodeState.ValueType,
        failure_reason: behavior_tree_pb2.FailureReason.ValueType = (
            behavior_tree_pb2.FAILURE_REASON_UNSPECIFIED
        ),
        failure_message: str = "",
        operation_state: OperationState.ValueType = executive_pb2.OPERATION_STATE_UNSPECIFIED,
    ) -> EventRecord:
        """Any state change (a node's or the operation's); `node_event` is the same for a
        node, without the operation state and the record returned (the hot path)."""
        self.last_sequence += 1
        record = _new_record(
            EventRecord,
            (
                self.operation,
                self.last_sequence,
                execution,
                tree_id,
                node_id,
                node_name,
                old_state,
                new_state,
                failure_reason,
                failure_message,
                _time_ns(),
                operation_state,
                "",
                "",
                None,
            ),
        )
        self.records.append(record)
        if failure_message or self.last_sequence >= self._charge_at:
            self._pend(self.last_sequence, len(failure_message))
        if operation_state:
            terminal = operation_state in OPERATION_ENDS
            self._terminal_sequence = self.last_sequence if terminal else 0
        if not self._flush_scheduled:
            self._flush_scheduled = True
            self._loop.call_soon(self._flush)
        return record

    def node_event(
        self,
        execution: int,
        tree_id: str,
        node_id: int,
        node_name: str,
        old_state: NodeState.ValueType,
        new_state: NodeState.ValueType,
        failure_reason: behavior_tree_pb2.FailureReason.ValueType = NO_REASON,
        failure_message: str = "",
    ) -> None:
        """A node's state change: the same record as `emit` makes, by the shortest path
        (each node run makes three or more of them; bench/control_flow.py)."""
        sequence = self.last_sequence = self.last_sequence + 1
        self.records.append(
            _new_record(
                EventRecord,
                (
                    self.operation,
                    sequence,
                    execution,
                    tree_id,
                    node_id,
                    node_name,
                    old_state,
                    new_state,
                    failure_reason,
                    failure_message,
                    _time_ns(),
                    0,
                    "",
                    "",
                    None,
                ),
            )
        )
        if failure_message or sequence >= self._charge_at:
            self._pend(sequence, len(failure_message))
        if not self._flush_scheduled:
            self._flush_scheduled = True
            self._loop.call_soon(self._flush)

    def node_started(
        self,
        execution: int,
        tree_id: str,
        node_id: int,
        node_name: str,
        old_state: NodeState.ValueType,
    ) -> None:
        """SELECTED, then RUNNING: the start of a node without a decorator condition or a
        debugger, two `node_event`s in one call (each its own sequence, time and charge)."""
        records, operation = self.records, self.operation
        sequence = self.last_sequence + 1
        self.last_sequence = sequence + 1
        records.append(
            _new_record(
                EventRecord,
                (
                    operation,
                    sequence,
                    execution,
                    tree_id,
                    node_id,
                    node_name,
                    old_state,
                    SELECTED,
                    NO_REASON,
                    "",
                    _time_ns(),
                    0,
                    "",
                    "",
                    None,
                ),
            )
        )
        records.append(
            _new_record(
                EventRecord,
                (
                    operation,
                    sequence + 1,
                    execution,
                    tree_id,
                    node_id,
                    node_name,
                    SELECTED,
                    RUNNING,
                    NO_REASON,
                    "",
                    _time_ns(),
                    0,
                    "",
                    "",
                    None,
                ),
            )
        )
        charge_at = self._charge_at
        if sequence + 1 >= charge_at:  # each charged as its own event would have been
            if sequence >= charge_at:
                self._charge(sequence)
            if sequence + 1 >= self._charge_at:
                self._charge(sequence + 1)
        if not self._flush_scheduled:
            self._flush_scheduled = True
            self._loop.call_soon(self._flush)

    def emit_write(
        self,
        key: str,
        type_url: str,
        value: bytes | int | None,
        size: int,
        tree_id: str = "",
        node_id: int = 0,
        node_name: str = "",
    ) -> int:
        """A blackboard write, in the same sequence as state changes; its number.

        As cheap as a state change: a plain tuple, no protobuf (to_proto builds one for
        a reader). `size` (key and value bytes) is charged to the record budget.
        """
        sequence = self.last_sequence = self.last_sequence + 1
        record = _new_record(
            EventRecord,
            (
                self.operation,
                sequence,
                self.execution,
                tree_id,
                node_id,
                node_name,
                0,
                0,
                0,
                "",
                time.time_ns(),
                0,
                key,
                type_url,
                value,
            ),
        )
        self.records.append(record)
        if type(value) is bytes and len(value) >= COUNTED_VALUE_BYTES:
            self.value_bytes += len(value)
        extra = self._extra = self._extra + size
        if extra > self._extra_room or sequence >= self._charge_at:
            self._charge(sequence)
        if not self._flush_scheduled:
            self._flush_scheduled = True
            self._loop.call_soon(self._flush)
        return sequence

    @property
    def budget(self) -> EventBudget | None:
        """The current execution's event budget (set at its start), charged per event."""
        return self._budget

    @budget.setter
    def budget(self, budget: EventBudget | None) -> None:
        self._budget = budget
        self._charged, self._extra = self.last_sequence, 0  # it counts from the next event
        if budget is None:
            self._charge_at = self._extra_room = NEVER
        else:
            room, self._extra_room = budget.room()
            self._charge_at = self.last_sequence + room

    def _pend(self, sequence: int, extra: int) -> None:
        """An event of sequence `sequence` adding `extra` bytes (its failure message)."""
        extra = self._extra = self._extra + extra
        if extra > self._extra_room or sequence >= self._charge_at:
            self._charge(sequence)

    def _charge(self, sequence: int) -> None:
        """Charge the budget with the events up to `sequence` (the latest one, being
        emitted) not charged yet, and their extra bytes; learn when the next charge is due."""
        budget = self._budget
        if budget is None:
            return
        events, self._charged = sequence - self._charged, sequence
        extra, self._extra = self._extra, 0
        room, extra_room = budget.charge_events(events, extra)
        self._charge_at, self._extra_room = sequence + room, extra_room

    def _flush(self) -> None:
        self._flush_scheduled = False
        count = self.last_sequence - self._flushed_sequence
        if count <= 0:
            return
        self._flushed_sequence = self.last_sequence
        self.recorder.on_events(self.records[-count:])

    def subscribe(self, subscriber: EventSubscriber) -> None:
        """Show `subscriber` every batch committed from now on (after those before it)."""
        self._subscribers.append(subscriber)

    def unsubscribe(self, subscriber: EventSubscriber) -> None:
        self._subscribers.remove(subscriber)

    def committed(self, sequence: int) -> None:
        """The recorder's acknowledgement: events up to `sequence` are committed (on the
        loop, in order). The newly committed ones go to the subscribers, then the log
        trims what it keeps in memory."""
        previous = self.committed_sequence
        if sequence > previous:
            self.committed_sequence = sequence
            subscribers = self._subscribers
            if len(subscribers) == 1:  # the live edge alone needs no list of them
                self.live.wake()
            else:
                batch = self.records[self._index_after(previous) : self._index_after(sequence)]
                for subscriber in subscribers:
                    subscriber.on_events(batch)
        terminal = self._terminal_sequence
        if terminal and self.committed_sequence >= terminal and not self.closed:
            self.closed = True
            for subscriber in self._subscribers:
                subscriber.on_close()
        if self._history is not None:
            window = min(WINDOW, KEEP_IN_MEMORY)
            if self.closed and not self.broken:
                self._trim(min(FINISHED_KEEP, window))
            elif len(self.records) > 2 * window:
                self._trim(window)
            if self.value_bytes > VALUE_BYTES_KEPT:
                self._trim(1)

    def _trim(self, keep: int) -> None:
        """Drop the oldest committed events from memory but `keep` (the store has them)."""
        committed = self._index_after(self.committed_sequence)  # those uncommitted stay too
        drop = min(len(self.records) - max(keep, 1), committed)  # follow() starts from the last
        if drop > 0:
            if self.value_bytes:  # counted over the shorter side (a finished log keeps 100)
                if drop <= len(self.records) - drop:
                    self.value_bytes -= _value_bytes(itertools.islice(self.records, drop))
                else:
                    self.value_bytes = _value_bytes(self.records[drop:])
            del self.records[:drop]
            if self._wire:  # the wire forms of dropped events go with them
                first = max(self.records[0].sequence, self.committed_sequence - WIRE_KEPT)
                self._wire = {k: v for k, v in self._wire.items() if k >= first}

    def reopen(self, execution: int) -> None:
        """An execution starts: watchers wait for its events."""
        self._execution_starts[execution] = self.last_sequence
        self.execution = execution  # blackboard writes from now on belong to it
        self.closed = False
        self._terminal_sequence = 0

    async def wait_committed(self, sequence: int) -> None:
        """Until the events up to `sequence` are committed, or the record breaks."""
        while self.committed_sequence < sequence and not self.broken:
            await self.live.wait()

    async def changed(self) -> None:
        """Until the next commit, failure or notify()."""
        await self.live.wait()

    def notify(self) -> None:
        """Wake whoever waits in changed() (something else about the record changed)."""
        self.live.wake()

    async def follow(self, after_sequence: int) -> AsyncIterator[EventRecord]:
        """Committed events after the given sequence, until the execution ends."""
        async for batch in self.follow_batches(after_sequence):
            for record in batch:
                yield record

    async def follow_batches(
        self, after_sequence: int, limit: int = MAX_BATCH_EVENTS
    ) -> AsyncIterator[list[EventRecord]]:
        """Committed events after the given sequence, until the execution ends, in lists:
        each holds every event committed since the previous one was taken (at most
        `limit`). A consumer that is slow to take them (a watcher whose client reads
        slowly) gets larger lists, so it catches up in fewer messages, not one per event."""
        position = after_sequence
        while True:
            if self.records and position + 1 < self.records[0].sequence and self._history:
                first_kept = self.records[0].sequence
                batch: list[EventRecord] = []
                for record in await self._history(position):  # dropped from memory already
                    if record.sequence >= first_kept:
                        break
                    batch.append(record)
                    ended = record.operation_state in OPERATION_ENDS
                    if ended or len(batch) >= limit:
                        position = record.sequence
                        yield batch
                        if ended:
                            return
                        batch = []
                if batch:
                    position = batch[-1].sequence
                    yield batch
                if self.records and position + 1 < self.records[0].sequence:
                    position = self.records[0].sequence - 1  # the record no longer has them
                continue
            if self.committed_sequence > position:
                start = self._index_after(position)
                end = min(self._index_after(self.committed_sequence), start + limit)
                batch = self.records[start:end]
                for index, record in enumerate(batch):
                    if record.operation_state in OPERATION_ENDS:
                        yield batch[: index + 1]
                        return  # this execution ended (a rerun is another stream)
                if batch:
                    position = batch[-1].sequence
                    yield batch
                continue
            if self.broken:
                raise RecordBroken(self.broken)
            if self.closed:
                return
            await self.live.wait()

    def wire_batch(self, records: list[EventRecord]) -> executive_pb2.NodeStateEventBatch:
        """The WatchOperationBatches message of these (consecutive, committed) records: the
        watchers at the live edge take the same lists, so the last few messages are kept
        (by first and last sequence) and shared instead of built once per watcher."""
        key = (records[0].sequence, records[-1].sequence)
        batch = self._batches.get(key)
        if batch is None:
            batch = executive_pb2.NodeStateEventBatch(events=[self.wire(r) for r in records])
            self._batches[key] = batch
            if len(self._batches) > BATCHES_KEPT:
                del self._batches[next(iter(self._batches))]  # the oldest built
        return batch

    def wire(self, record: EventRecord) -> executive_pb2.NodeStateEvent:
        """The record's wire form, built once for every watcher of the live edge (none
        modifies it); WIRE_KEPT bounds how many are kept."""
        sequence = record.sequence
        event = self._wire.get(sequence)
        if event is not None:
            return event
        event = to_proto(record)
        if self.records and sequence >= self.records[0].sequence:  # not one read back
            self._wire[sequence] = event
            if len(self._wire) > 2 * WIRE_KEPT:
                cutoff = self.committed_sequence - WIRE_KEPT
                self._wire = {k: v for k, v in self._wire.items() if k > cutoff}
        return event

    def close_for_good(self) -> None:
        """No events will ever come (the operation was deleted): watchers end."""
        self.closed = True
        for subscriber in self._subscribers:
            subscriber.on_close()

    def release(self) -> None:
        """The executive forgets the operation: drop what points back at it (the commit
        callback and the budget close over it), so reference counting frees it at once
        instead of a full garbage collection later (Operation.release)."""
        self.recorder = _FORGOTTEN
        self._subscribers = [self.live]
        self.budget = None  # it closes over the operation
        self._wire = {}
        self._batches = {}

    def break_record(self, message: str) -> None:
        """A write failed: watchers get what was committed, then this error.

        The events after the last committed one are dropped and numbering goes on from
        there, so what the operation emits next (its end) can still reach the record
        without a gap, and the record never holds events no one could have been shown.
        """
        self.broken = message
        renumbered = self.last_sequence - self.committed_sequence
        self._charged -= renumbered  # the events not charged yet stay pending
        self._charge_at -= renumbered
        keep = self._index_after(self.committed_sequence)
        del self.records[keep:]
        self.value_bytes = _value_bytes(self.records)
        self.last_sequence = self._flushed_sequence = self.committed_sequence
        if self._terminal_sequence > self.committed_sequence:
            self._terminal_sequence = 0
        self.live.wake()  # watchers raise RecordBroken; the run's FAILED end may follow

    def _index_after(self, sequence: int) -> int:
        """Index of the first record with a larger sequence (records are sorted)."""
        if not self.records:
            return 0
        first = self.records[0].sequence
        index = max(0, sequence - first + 1)
        # Sequences are contiguous within one log, so this is exact.
        return min(index, len(self.records))

    def first_sequence_of_execution(self, execution: int) -> int:
        """The sequence just before the execution's first event."""
        return self._execution_starts.get(execution, self.last_sequence)

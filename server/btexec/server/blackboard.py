"""One operation's blackboard: protobuf values under string keys.

A value can arrive as a message, a packed Any, a counter (int) or a CEL value
(Data nodes); each is converted to the other forms only when someone asks,
and the CEL form is computed at most once per write, so a condition that
reads a key many times pays the conversion once.

The blackboard is a Mapping from key to CEL value, which is what the CEL
engine evaluates over; a missing key raises KeyError there.

It counts the bytes it holds (keys plus serialized values) for the operation's budget
(budget.py): a write from the tree past `max_bytes` calls `on_full` (the operation
fails); a client's write is checked first with `check_room` (refused, nothing written).

Every write and removal goes through the operation's event seam (`log`, events.py) as a
numbered event holding the key and the value's bytes as it already has them (the Any a
skill returned, the packed CEL result, a counter's int), so no protobuf is built for it.
`clear` emits nothing: each execution starts with an empty blackboard, and its first
event (the operation's RUNNING) stands for the clear. A writer node, when the caller
names it (`node`), is named in its event; a client's write names none.

Big values (DESIGN §10: nothing holds the loop over 50 ms): a value over
:data:`SLICE_BYTES` serialized is converted to CEL only inside a slice (``cel/slicing.py``),
where the conversion pauses every few hundred elements; an inline read of it raises
``CelCostError`` for the inline cost, so the evaluation starts again in slices. And the CEL
form of a value over :data:`CACHE_MAX_BYTES` is not kept: it is one GC-tracked object per
element (350,000 for a 3.8 MB ListValue), which made every later full collection take
130-140 ms; it is converted again, in slices, by each evaluation that reads it, and freed
in slices after (``release``).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterator, Mapping
from typing import TYPE_CHECKING, Any, Protocol

from btexec.server import budget, cel_values
from btexec.server.cel import cost
from btexec.server.cel.errors import CelCostError
from btexec.server.cel.pacing import free_paced, in_slice, must_slice
from celpy import celtypes
from google.protobuf import any_pb2, wrappers_pb2
from google.protobuf.message import Message

if TYPE_CHECKING:
    from btexec.server.events import EventLog


class Writer(Protocol):
    """The node writing (RuntimeNode has these): named in the write's event."""

    tree_id: str
    node_id: int
    name: str


MessageResolver = Callable[[any_pb2.Any], Message]
"""Unpacks an Any into a message of its type (raises KeyError for unknown types)."""

_UNSET: Any = object()
INT64_TYPE_URL = "type.googleapis.com/google.protobuf.Int64Value"
COUNTER_BYTES = 16  # a counter's share: an Int64Value, packed

SLICE_BYTES = 32 * 1024
"""Serialized bytes past which a value converts to CEL only in slices (~3,000 numbers:
a few ms of conversion, like the inline cost)."""

CACHE_MAX_BYTES = 256 * 1024
"""Serialized bytes past which a value's CEL form is not kept after the evaluation that
needed it (~25,000 numbers: ~10 ms added to every full collection while kept)."""


class BlackboardFull(Exception):
    """A write would take the blackboard past its budget; the message names the limit."""


class _Entry:
    __slots__ = ("_any", "_cel", "_message", "size", "type_url")

    def __init__(
        self,
        type_url: str,
        message: Message | None,
        packed: any_pb2.Any | None,
        cel: Any,
        size: int,
    ) -> None:
        self.type_url = type_url
        self._message = message
        self._any = packed
        self._cel = cel
        self.size = size  # the key's length plus the value's serialized bytes

    def cel(self, key: str, resolve: MessageResolver) -> Any:
        """The CEL form (see the module docstring for big values)."""
        value = self._cel
        if value is not _UNSET:
            return value
        if self.size > SLICE_BYTES and must_slice():
            raise CelCostError(
                f"reading blackboard key {key!r} ({self.size} bytes) needs more than "
                "the inline cost (cel inline cost)",
                "cel inline cost",
                cost.current(),
            )
        value = cel_values.message_to_cel(self.message(resolve), resolve)
        if self.size <= CACHE_MAX_BYTES:
            self._cel = value
        return value

    def message(self, resolve: MessageResolver) -> Message:
        if self._message is None:
            assert self._any is not None
            unpack = cel_values.unpack_paced if in_slice() else cel_values.unpack_any
            self._message = unpack(self._any, resolve)
        return self._message

    @property
    def kept(self) -> bool:
        """Whether the CEL form is kept (False: each read converts anew)."""
        return self._cel is not _UNSET or self.size <= CACHE_MAX_BYTES


class Prepared:
    """A write made again and again as it is (a Data node's literal value): its entry, type,
    bytes and size are worked out once, when the tree is compiled, instead of at every write
    (each was a protobuf call and the entry an object: ~0.4 us of a ~5 us node run,
    bench/control_flow.py). The one entry is shared by every write of it: what it caches
    (the unpacked message, the CEL form) is the same for each, and nobody modifies either."""

    __slots__ = ("entry", "key", "payload", "size", "type_url", "value")

    def __init__(self, key: str, value: any_pb2.Any, message: Message | None = None) -> None:
        """``message``: ``value`` unpacked, when the caller has it (not parsed again)."""
        self.key = key
        self.value = value
        self.type_url = value.type_url
        self.payload = value.value
        self.size = len(key) + value.ByteSize()
        self.entry = _Entry(self.type_url, message, value, _UNSET, self.size)


class Frozen(Mapping[str, Any]):
    """Some keys' values as they are now, converted to CEL when read (a sliced evaluation's
    view: the loop may write the blackboard between its slices)."""

    def __init__(self, entries: dict[str, _Entry], resolve: MessageResolver) -> None:
        self._entries = entries
        self._resolve = resolve

    def __getitem__(self, key: str) -> Any:
        return self._entries[key].cel(key, self._resolve)

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def release(self, values: Mapping[str, Any]) -> None:
        """Frees, in paced steps, the CEL forms in ``values`` (read from this view) that are
        not kept and that nothing else holds: freeing 350,000 elements at once is ~30 ms."""
        for key in list(values):  # not items(): its iterator holds the last pair
            entry = self._entries.get(key)
            if entry is not None and not entry.kept:
                free_paced([values[key]], held_elsewhere=1)  # 1: ``values`` keeps it


class Blackboard(Mapping[str, Any]):
    def __init__(
        self,
        resolve: MessageResolver,
        max_bytes: int = 0,
        on_full: Callable[[str], None] | None = None,
    ) -> None:
        self._resolve = resolve
        self._entries: dict[str, _Entry] = {}
        self._waiters: dict[str, list[asyncio.Future[None]]] = {}
        self.version = 0
        self.bytes = 0
        self.max_bytes = max_bytes  # 0: no limit
        self.on_full = on_full
        self.log: EventLog | None = None  # where writes are recorded (a live operation's)

    # -- writes --------------------------------------------------------------

    def set_message(self, key: str, message: Message, node: Writer | None = None) -> None:
        url = "type.googleapis.com/" + message.DESCRIPTOR.full_name
        size = len(key) + len(url) + message.ByteSize()
        self._put(key, _Entry(url, message, None, _UNSET, size))
        if self.log is not None:
            self._record(key, url, message.SerializeToString(), size, node)

    def set_any(
        self,
        key: str,
        value: any_pb2.Any,
        node: Writer | None = None,
        message: Message | None = None,
    ) -> None:
        """``message``: ``value`` unpacked, when the caller has it (not parsed again)."""
        url = value.type_url
        size = len(key) + value.ByteSize()
        self._put(key, _Entry(url, message, value, _UNSET, size))
        log = self.log
        if log is not None:  # inlined _record: a Task result is the most frequent write
            if node is None:
                log.emit_write(key, url, value.value, size)
            else:
                log.emit_write(key, url, value.value, size, node.tree_id, node.node_id, node.name)

    def set_prepared(self, write: Prepared, node: Writer | None = None) -> None:
        """``set_any`` of a prepared write: the same value, the same event."""
        key = write.key
        self._put(key, write.entry)
        log = self.log
        if log is not None:
            if node is None:
                log.emit_write(key, write.type_url, write.payload, write.size)
            else:
                log.emit_write(
                    key,
                    write.type_url,
                    write.payload,
                    write.size,
                    node.tree_id,
                    node.node_id,
                    node.name,
                )

    def set_counter(self, key: str, value: int, node: Writer | None = None) -> None:
        """Loop and Retry counters: stored as Int64Value, seen by CEL as int."""
        size = len(key) + COUNTER_BYTES
        self._put(key, _Entry(INT64_TYPE_URL, None, None, celtypes.IntType(value), size))
        if self.log is not None:
            self._record(key, INT64_TYPE_URL, value, size, node)

    def set_cel(self, key: str, value: Any, node: Writer | None = None) -> None:
        """A CEL result (Data nodes): packed as a wrapper, Struct or ListValue on demand."""
        packed = cel_values.cel_to_any(value)
        url = packed.type_url
        size = len(key) + packed.ByteSize()
        kept = value if size <= CACHE_MAX_BYTES else _UNSET  # a big one: see the docstring
        self._put(key, _Entry(url, None, packed, kept, size))
        if self.log is not None:
            self._record(key, url, packed.value, size, node)

    def remove(self, key: str, node: Writer | None = None) -> bool:
        entry = self._entries.pop(key, None)
        if entry is None:
            return False
        self.bytes -= entry.size
        self.version += 1
        if self.log is not None:
            self._record(key, "", None, len(key), node)
        return True

    def _record(
        self, key: str, type_url: str, value: bytes | int | None, size: int, node: Writer | None
    ) -> None:
        assert self.log is not None
        if node is None:
            self.log.emit_write(key, type_url, value, size)
        else:
            self.log.emit_write(key, type_url, value, size, node.tree_id, node.node_id, node.name)

    def clear(self) -> None:
        """Empty it for a new execution (no event: the execution's first one implies it)."""
        self._entries.clear()
        self.bytes = 0
        self.version += 1

    def check_room(self, key: str, value: any_pb2.Any) -> None:
        """Raise BlackboardFull if writing this value under key would exceed max_bytes."""
        old = self._entries.get(key)
        after = self.bytes + len(key) + value.ByteSize() - (old.size if old else 0)
        if self.max_bytes and after > self.max_bytes:
            raise BlackboardFull(budget.blackboard_message(self.max_bytes, after, refused=True))

    def _put(self, key: str, entry: _Entry) -> None:
        old = self._entries.get(key)
        self._entries[key] = entry
        self.bytes += entry.size - (old.size if old is not None else 0)
        self.version += 1
        if self.max_bytes and self.bytes > self.max_bytes and self.on_full is not None:
            self.on_full(budget.blackboard_message(self.max_bytes, self.bytes))
        if self._waiters:  # rarely anyone: one test instead of a pop per write
            waiters = self._waiters.pop(key, None)
            if waiters:
                for waiter in waiters:
                    if not waiter.done():
                        waiter.set_result(None)

    # -- reads ---------------------------------------------------------------

    def __getitem__(self, key: str) -> Any:
        """The CEL value of a key (converted once per write)."""
        entry = self._entries[key]
        value = entry._cel
        if value is _UNSET:
            return entry.cel(key, self._resolve)
        return value

    def frozen(self, keys: frozenset[str], prefix: str = "") -> Frozen:
        """A view of ``keys`` (those present, each under ``prefix``: a tree call's scope) as
        they are now, for a sliced evaluation."""
        entries = self._entries
        return Frozen(
            {key: entries[prefix + key] for key in keys if prefix + key in entries}, self._resolve
        )

    def __contains__(self, key: object) -> bool:
        return key in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def type_url(self, key: str) -> str:
        return self._entries[key].type_url

    def get_any(self, key: str) -> any_pb2.Any:
        entry = self._entries[key]
        if entry._any is None:
            packed = any_pb2.Any()
            if entry._message is not None:
                packed.Pack(entry._message)
            else:
                packed.Pack(wrappers_pb2.Int64Value(value=int(entry._cel)))
            entry._any = packed
        return entry._any

    def get_int(self, key: str, default: int) -> int:
        """A counter's current value (it may have been written from outside)."""
        entry = self._entries.get(key)
        if entry is None or entry.size > SLICE_BYTES:  # a big value is no count
            return default
        try:
            value = self[key]
        except cel_values.ConversionError:
            return default  # written from outside as something that is not a number
        if isinstance(value, int) and not isinstance(value, (bool, celtypes.BoolType)):
            return int(value)  # a CEL bool is an int subclass too: not a count
        return default

    def snapshot(self) -> dict[str, any_pb2.Any]:
        return {key: self.get_any(key) for key in self._entries}

    # -- waiting -------------------------------------------------------------

    def close(self, reason: str) -> None:
        """The operation is gone: whoever awaits a key gets KeyError(reason)."""
        for waiters in self._waiters.values():
            for waiter in waiters:
                if not waiter.done():
                    waiter.set_exception(KeyError(reason))
        self._waiters.clear()

    async def wait_for(self, key: str) -> None:
        """Return when the key exists."""
        while key not in self._entries:
            waiter: asyncio.Future[None] = asyncio.get_running_loop().create_future()
            self._waiters.setdefault(key, []).append(waiter)
            try:
                await waiter
            finally:
                pending = self._waiters.get(key)
                if pending and waiter in pending:
                    pending.remove(waiter)

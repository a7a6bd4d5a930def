"""One operation's blackboard: protobuf values under string keys.

A value can arrive as a message, a packed Any, a counter (int) or a CEL value
(Data nodes); each is converted to the other forms only when someone asks,
and the CEL form is computed at most once per write, so a condition that
reads a key many times pays the conversion once.

The blackboard is a Mapping from key to CEL value, which is what the CEL
engine evaluates over; a missing key raises KeyError there.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Iterator, Mapping
from typing import Any

from btexec.server import cel_values
from celpy import celtypes
from google.protobuf import any_pb2, wrappers_pb2
from google.protobuf.message import Message

MessageResolver = Callable[[any_pb2.Any], Message]
"""Unpacks an Any into a message of its type (raises KeyError for unknown types)."""

_UNSET: Any = object()
INT64_TYPE_URL = "type.googleapis.com/google.protobuf.Int64Value"


class _Entry:
    __slots__ = ("_any", "_cel", "_message", "type_url")

    def __init__(
        self, type_url: str, message: Message | None, packed: any_pb2.Any | None, cel: Any
    ) -> None:
        self.type_url = type_url
        self._message = message
        self._any = packed
        self._cel = cel


class Blackboard(Mapping[str, Any]):
    def __init__(self, resolve: MessageResolver) -> None:
        self._resolve = resolve
        self._entries: dict[str, _Entry] = {}
        self._waiters: dict[str, list[asyncio.Future[None]]] = {}
        self.version = 0

    # -- writes --------------------------------------------------------------

    def set_message(self, key: str, message: Message) -> None:
        url = "type.googleapis.com/" + message.DESCRIPTOR.full_name
        self._put(key, _Entry(url, message, None, _UNSET))

    def set_any(self, key: str, value: any_pb2.Any) -> None:
        self._put(key, _Entry(value.type_url, None, value, _UNSET))

    def set_counter(self, key: str, value: int) -> None:
        """Loop and Retry counters: stored as Int64Value, seen by CEL as int."""
        self._put(key, _Entry(INT64_TYPE_URL, None, None, celtypes.IntType(value)))

    def set_cel(self, key: str, value: Any) -> None:
        """A CEL result (Data nodes): packed as a wrapper, Struct or ListValue on demand."""
        packed = cel_values.cel_to_any(value)
        self._put(key, _Entry(packed.type_url, None, packed, value))

    def remove(self, key: str) -> bool:
        if self._entries.pop(key, None) is None:
            return False
        self.version += 1
        return True

    def clear(self) -> None:
        self._entries.clear()
        self.version += 1

    def _put(self, key: str, entry: _Entry) -> None:
        self._entries[key] = entry
        self.version += 1
        waiters = self._waiters.pop(key, None)
        if waiters:
            for waiter in waiters:
                if not waiter.done():
                    waiter.set_result(None)

    # -- reads ---------------------------------------------------------------

    def __getitem__(self, key: str) -> Any:
        """The CEL value of a key (converted once per write)."""
        entry = self._entries[key]
        if entry._cel is _UNSET:
            entry._cel = cel_values.message_to_cel(self._message_of(entry), self._resolve)
        return entry._cel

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
        if entry is None:
            return default
        try:
            value = self[key]
        except cel_values.ConversionError:
            return default  # written from outside as something that is not a number
        if isinstance(value, int) and not isinstance(value, bool):
            return int(value)
        return default

    def _message_of(self, entry: _Entry) -> Message:
        if entry._message is None:
            assert entry._any is not None
            entry._message = cel_values.unpack_any(entry._any, self._resolve)
        return entry._message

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

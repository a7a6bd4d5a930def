"""How a committed batch of events is kept in one event_batches row (schema.py).

Every field of every event in one flat list, pickled, and read back by an
unpickler that builds nothing but lists, ints, strings, bytes and None.

A blackboard write's value is its serialized bytes (or a counter's int) in the same
list: no protobuf is built to store it. A batch stored before blackboard writes were
events has the first OLD_WIDTH fields of each event and reads back with empty writes.
"""

from __future__ import annotations

import io
import pickle
from collections.abc import Iterable, Iterator, Sequence
from itertools import chain
from typing import Any

from btexec.server.events import WRITE_FIELDS, EventRecord
from btexec.server.store.errors import StoreError

FIELDS = (
    "operation",
    "sequence",
    "execution",
    "tree_id",
    "node_id",
    "node_name",
    "old_state",
    "new_state",
    "failure_reason",
    "failure_message",
    "time_ns",
    "operation_state",
    "key",
    "type_url",
    "value",
)
"""The stored layout of an event: a batch is the flat tuple of its events' fields in this order."""

WIDTH = len(FIELDS)
OLD_WIDTH = WIDTH - WRITE_FIELDS
_NO_WRITE = ("", "", None)
if EventRecord._fields != FIELDS:  # the stored layout is the record's own: flattening is C-fast
    raise ImportError("EventRecord's fields changed: add a new EVENTS_FORMAT and a migration")
PICKLE_PROTOCOL = 5


def _flatten(events: Iterable[EventRecord]) -> list[Any]:
    """Every field of every event, in FIELDS order (chain and list run in C)."""
    return list(chain.from_iterable(events))


def encode_events(events: Iterable[EventRecord]) -> bytes:
    """A batch as stored in event_batches.data: the flat list, pickled (protocol 5).

    Pickle because it runs in C, memoizes the repeated strings (the operation name,
    node names) and its protocols stay readable across Python versions; only
    ints, strings, bytes and None in a list are stored, and `_Plain` reads nothing else.
    """
    return pickle.dumps(_flatten(events), PICKLE_PROTOCOL)


class _Plain(pickle.Unpickler):
    """Unpickles plain values only (no classes): a damaged or crafted row cannot run code."""

    def find_class(self, module: str, name: str) -> Any:
        raise pickle.UnpicklingError(f"a stored event batch names {module}.{name}")


def decode_events(operation: str, data: bytes, count: int) -> list[EventRecord]:
    """The events of one batch row, checked for shape (the file may be damaged)."""
    try:
        flat = _Plain(io.BytesIO(data)).load()
    except Exception as error:  # whatever a damaged pickle raises
        raise StoreError(f"events of {operation} are unreadable: {error!r}") from None
    width = WIDTH if isinstance(flat, list) and len(flat) == count * WIDTH else OLD_WIDTH
    if (
        not isinstance(flat, list)
        or len(flat) != count * width
        or flat[0::width].count(operation) != count
    ):
        raise StoreError(f"events of {operation} are damaged (a batch of {count} does not parse)")
    rows = zip(*[iter(flat)] * width, strict=True)
    if width == OLD_WIDTH:  # stored before blackboard writes were events
        return [EventRecord._make(row + _NO_WRITE) for row in rows]
    return list(map(EventRecord._make, rows))


def batches(events: Sequence[EventRecord]) -> Iterator[tuple[str, list[Any]]]:
    """Each operation's run of events, flattened (a batch is normally one operation's)."""
    flat = _flatten(events)
    operations = flat[0::WIDTH]
    if operations.count(operations[0]) == len(operations):  # C speed, and the usual case
        yield operations[0], flat
        return
    start = 0
    for index in range(1, len(operations) + 1):
        if index == len(operations) or operations[index] != operations[start]:
            yield operations[start], flat[start * WIDTH : index * WIDTH]
            start = index

"""How the SQL records encode what they keep, for both of them (SQLite and PostgreSQL).

An operation's row (its columns, its failure), an event batch's row, the events read back
from batch rows, and the states and bounds both records go by. The two records keep the same
rows in the same encodings, so `event_batches.decode_events` and `stored_record` read both;
this module is where that sameness is written down, once.
"""

from __future__ import annotations

import json
import pickle
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from btexec.server.events import EventRecord
from btexec.server.store import schema
from btexec.server.store.base import OperationRecord
from btexec.server.store.errors import StoreError
from btexec.server.store.event_batches import PICKLE_PROTOCOL, WIDTH, batches, decode_events
from btexec.server.store.sql_dialect import Where
from btexec.v1 import behavior_tree_pb2, executive_pb2
from btexec.v1.enums import OPERATION_ENDS
from google.protobuf.message import DecodeError

ACTIVE = (
    executive_pb2.OPERATION_STATE_RUNNING,
    executive_pb2.OPERATION_STATE_SUSPENDING,
    executive_pb2.OPERATION_STATE_SUSPENDED,
    executive_pb2.OPERATION_STATE_CANCELING,
)
"""States of an operation under way: what a restart finds interrupted."""
TERMINAL = tuple(sorted(OPERATION_ENDS))  # btexec.v1.enums's, as SQL parameters
RESTARTED = behavior_tree_pb2.FAILURE_REASON_EXECUTIVE_RESTARTED
NO_FAILURE_REASON = behavior_tree_pb2.FAILURE_REASON_UNSPECIFIED
UNSPECIFIED_NODE_STATE = behavior_tree_pb2.NODE_STATE_UNSPECIFIED  # an operation's event
RESTARTED_MESSAGE = "executive restarted"
AUDIT_KEEP = 1_000_000
"""Audit entries kept (about 150 bytes each: ~150 MB at most); older ones are dropped, so a
flood of refused calls cannot fill the disk. --keep-for also drops entries older than it."""
AUDIT_TRIM_EVERY = 1000  # appended entries between two trims to AUDIT_KEEP

COLUMNS = (
    "tree_name",
    "state",
    "create_time",
    "start_time",
    "end_time",
    "execution",
    "last_sequence",
    "failure_reason",
    "failure_message",
    "failure",
    "blackboard_keys",
    "creator",
)
"""An operation row's columns besides its key (`id`) and its tree, in the order
`operation_values` gives them."""
OPERATION_COLUMNS = "id, tree, " + ", ".join(COLUMNS)
BATCH_COLUMNS = ("operation_id", "first_sequence", "last_sequence", "count", "format", "data")
"""An event_batches row, in BatchRow order (`data` is bytes)."""

BatchRow = tuple[str, int, int, int, int, bytes]


def failure_columns(failure: executive_pb2.NodeFailure | None) -> dict[str, Any]:
    """An operation row's failure: reason and message to query by, the message itself."""
    if failure is None:
        return {"failure_reason": None, "failure_message": None, "failure": None}
    return {
        "failure_reason": failure.failure_reason,
        "failure_message": failure.failure_message,
        "failure": failure.SerializeToString(),
    }


def operation_values(record: OperationRecord) -> dict[str, Any]:
    """The row of `record` but its id and tree, column by column in COLUMNS order."""
    return {
        "tree_name": record.tree.name,
        "state": record.state,
        "create_time": record.create_time,
        "start_time": record.start_time,
        "end_time": record.end_time,
        "execution": record.execution,
        "last_sequence": record.last_sequence,
        **failure_columns(record.failure),
        "blackboard_keys": json.dumps(record.blackboard_keys),
        "creator": record.creator,
    }


def batch_rows(events: Sequence[EventRecord]) -> tuple[list[BatchRow], int]:
    """Each operation's run of events as one event_batches row; and their size."""
    rows: list[BatchRow] = []
    for name, flat in batches(events):
        ident = name.removeprefix("operations/")
        count = len(flat) // WIDTH
        first, last = flat[1], flat[-WIDTH + 1]
        if last - first + 1 != count:  # the EventLog numbers them one by one
            raise StoreError(f"events {first}..{last} of {name} are not contiguous")
        data = pickle.dumps(flat, PICKLE_PROTOCOL)
        rows.append((ident, first, last, count, schema.EVENTS_FORMAT, data))
    return rows, sum(len(row[5]) for row in rows)


def events_from_rows(
    name: str, rows: Iterable[Mapping[str, Any]], after_sequence: int = 0
) -> list[EventRecord]:
    """The events of operation `name` after `after_sequence`, from its batch rows in order
    (`first_sequence`, `count`, `format`, `data`)."""
    events: list[EventRecord] = []
    for row in rows:
        if row["format"] != schema.EVENTS_FORMAT:
            raise StoreError(
                f"events of {name} are in format {row['format']}, which this btexec cannot read"
            )
        batch = decode_events(name, bytes(row["data"]), row["count"])
        skip = max(0, after_sequence - row["first_sequence"] + 1)
        events.extend(batch[skip:] if skip else batch)
    return events


def filter_operations(where: Where, states: Iterable[int], creator: str | None) -> Where:
    """Only operations in `states` (none: in any), of `creator` (None: anyone's): the filter
    of ListOperations, on one store's rows or across a fleet's (fleet_query.py)."""
    wanted = sorted(set(states))
    if wanted:
        where.among("state", wanted)
    if creator is not None:
        where.add("creator = %s", creator)
    return where


def tree_from_row(data: bytes, what: str) -> behavior_tree_pb2.BehaviorTree:
    """A stored tree; StoreError naming `what` (which tree, where) when it is damaged."""
    tree = behavior_tree_pb2.BehaviorTree()
    try:
        tree.ParseFromString(bytes(data))
    except DecodeError as error:
        raise StoreError(f"{what} cannot be read: {error}") from None
    return tree

"""What the crash-consistency test checks: the record read straight from the SQLite file or
the PostgreSQL database, and the rules (DESIGN §10) that everything a client was told must
satisfy against it.

The file is read with plain sqlite3, the database with plain psycopg in one REPEATABLE READ
transaction (the executive holds the store's lock, and a test must not trust the code under
test to read its own record back).
"""

from __future__ import annotations

import re
import sqlite3
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from btexec.server.events import EventRecord
from btexec.server.replay import replay
from btexec.server.store.event_batches import decode_events
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

ACCEPTED = ex.OPERATION_STATE_ACCEPTED
TERMINAL = frozenset(
    {ex.OPERATION_STATE_SUCCEEDED, ex.OPERATION_STATE_FAILED, ex.OPERATION_STATE_CANCELED}
)
ACTIVE = frozenset(
    {
        ex.OPERATION_STATE_RUNNING,
        ex.OPERATION_STATE_SUSPENDING,
        ex.OPERATION_STATE_SUSPENDED,
        ex.OPERATION_STATE_CANCELING,
    }
)
RESTARTED = bt.FAILURE_REASON_EXECUTIVE_RESTARTED


def state_name(state: int) -> str:
    return ex.OperationState.Name(state).removeprefix("OPERATION_STATE_")  # type: ignore[arg-type]


@dataclass(frozen=True)
class Told:
    """One thing a client learnt from an answer or a stream event."""

    operation: str  # the id, without "operations/"
    via: str  # the RPC
    state: int  # the operation's state (0 for a node event)
    sequence: int  # the answer's last_sequence, or the event's sequence
    failure: tuple[int, str] | None = None  # (reason, message) of a FAILED answer
    event: tuple[int, int, int, int, str] | None = None  # a streamed event's content

    def __str__(self) -> str:
        what = state_name(self.state) if self.state else f"event {self.event}"
        return f"{self.via} told {what} at sequence {self.sequence}"


@dataclass
class Stored:
    """One operation as the file holds it: its row and its events."""

    state: int
    last_sequence: int
    execution: int
    failure: tuple[int, str] | None
    events: list[EventRecord] = field(default_factory=list)
    blackboard: dict[str, tuple[str, bytes]] = field(default_factory=dict)  # key: (type, value)

    def state_at(self, sequence: int) -> int:
        """The operation's state as its events say after `sequence`."""
        state = ACCEPTED
        for event in self.events:
            if event.sequence > sequence:
                break
            if event.operation_state:
                state = event.operation_state
        return state


Record = Path | str
"""An SQLite file, or a PostgreSQL URL (its tables are in the schema btexec)."""


class _Postgres:
    """The few reads below on a PostgreSQL record: the same SQL, its tables in btexec, one
    snapshot for the whole read."""

    def __init__(self, url: str) -> None:
        import psycopg

        self.conn = psycopg.connect(url)
        self.conn.isolation_level = psycopg.IsolationLevel.REPEATABLE_READ
        self.conn.read_only = True

    def execute(self, sql: str, parameters: Sequence[Any] = ()) -> Any:
        if sql == "BEGIN":
            return None  # the first query begins the transaction
        sql = re.sub(
            r"\b(FROM|JOIN) (operations|event_batches|blackboards)\b", r"\1 btexec.\2", sql
        )
        return self.conn.execute(sql.replace("?", "%s").encode(), list(parameters))

    def close(self) -> None:
        self.conn.close()


def _connect(db: Record) -> Any:
    if isinstance(db, str):
        return _Postgres(db)
    conn = sqlite3.connect(db, timeout=10.0)
    conn.execute("PRAGMA query_only = ON")
    return conn


def _stored(conn: Any, row: tuple[Any, ...]) -> tuple[str, Stored]:
    ident, state, last, execution, failure = row
    reason_message = None
    if failure is not None:
        parsed = ex.NodeFailure.FromString(failure)
        reason_message = (parsed.failure_reason, parsed.failure_message)
    stored = Stored(int(state), int(last), int(execution), reason_message)
    name = f"operations/{ident}"
    for count, data in conn.execute(
        "SELECT count, data FROM event_batches WHERE operation_id = ? ORDER BY first_sequence",
        [ident],
    ):
        stored.events.extend(decode_events(name, data, count))
    for key, type_url, value in conn.execute(
        "SELECT key, type_url, value FROM blackboards WHERE operation_id = ?", [ident]
    ):
        stored.blackboard[str(key)] = (str(type_url), bytes(value))
    return str(ident), stored


_ROW = "SELECT id, state, last_sequence, execution, failure FROM operations"


def read_record(db: Record) -> dict[str, Stored]:
    """Every operation in the file (one read transaction: a consistent view)."""
    conn = _connect(db)
    try:
        conn.execute("BEGIN")
        return dict(_stored(conn, row) for row in conn.execute(_ROW).fetchall())
    finally:
        conn.close()


def read_some(db: Record, idents: set[str]) -> dict[str, Stored]:
    """The named operations that the file has (one read transaction)."""
    conn = _connect(db)
    try:
        conn.execute("BEGIN")
        found = {}
        for ident in idents:
            row = conn.execute(f"{_ROW} WHERE id = ?", [ident]).fetchone()
            if row is not None:
                found[ident] = _stored(conn, row)[1]
        return found
    finally:
        conn.close()


def read_one(db: Record, ident: str) -> Stored | None:
    conn = _connect(db)
    try:
        conn.execute("BEGIN")
        row = conn.execute(f"{_ROW} WHERE id = ?", [ident]).fetchone()
        return None if row is None else _stored(conn, row)[1]
    finally:
        conn.close()


def told_problems(told: Told, stored: Stored | None) -> list[str]:
    """What contradicts `told` in the record: everything told must be recorded."""
    if stored is None:
        return [f"{told}, but the record has no such operation"]
    problems = []
    last = stored.events[-1].sequence if stored.events else 0
    if told.sequence > last:
        problems.append(f"{told}, but the record's events end at {last}")
    elif told.event is not None:
        event = stored.events[told.sequence - 1]
        got = (
            event.node_id,
            event.new_state,
            event.operation_state,
            event.failure_reason,
            event.failure_message,
        )
        if event.sequence != told.sequence or got != told.event:
            problems.append(f"{told}, but the record has {got} there")
    elif stored.state_at(told.sequence) != told.state:
        problems.append(
            f"{told}, but the record's events say {state_name(stored.state_at(told.sequence))}"
        )
    if told.state in TERMINAL and (stored.state, stored.last_sequence, stored.failure) != (
        told.state,
        told.sequence,
        told.failure,
    ):
        problems.append(
            f"{told} {told.failure or ''}, but the record says {state_name(stored.state)} "
            f"at {stored.last_sequence} {stored.failure or ''}"
        )
    if told.state and told.state != ACCEPTED and stored.state == ACCEPTED:
        problems.append(f"{told}, but the record has it ACCEPTED (never started)")
    return problems


def consistency_problems(ident: str, stored: Stored) -> list[str]:
    """How the row and the events disagree, in a record at rest (after recovery)."""
    problems = []
    sequences = [event.sequence for event in stored.events]
    last = sequences[-1] if sequences else 0
    if sequences != list(range(1, last + 1)):
        problems.append(f"{ident}: event sequences are not 1..{last}: {sequences}")
    if stored.last_sequence != last:
        problems.append(f"{ident}: row last_sequence {stored.last_sequence}, events end at {last}")
    if stored.state in ACTIVE:
        problems.append(f"{ident}: still {state_name(stored.state)} after the restart")
    implied = stored.state_at(last)
    if implied != stored.state:
        problems.append(
            f"{ident}: row says {state_name(stored.state)}, events say {state_name(implied)}"
        )
    if stored.events and stored.events[-1].execution != stored.execution:
        problems.append(
            f"{ident}: row execution {stored.execution}, last event's {stored.events[-1].execution}"
        )
    last_execution = [e for e in stored.events if e.execution == stored.execution]
    replayed = replay(last_execution).values  # every write is an event (issue 11)
    if {k: (v.type_url, v.value) for k, v in replayed.items()} != stored.blackboard:
        problems.append(
            f"{ident}: blackboard {sorted(stored.blackboard)} is not what its events replay "
            f"to ({sorted(replayed)})"
        )
    restarted_row = stored.failure is not None and stored.failure[0] == RESTARTED
    restarted_event = bool(stored.events) and stored.events[-1].failure_reason == RESTARTED
    if restarted_row != restarted_event:
        problems.append(f"{ident}: row and last event disagree on 'executive restarted'")
    return problems

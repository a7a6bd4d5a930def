"""The durable record: operations, events and blackboards in one SQLite file (DESIGN §8).

Written through sqlite-utils, WAL mode, synchronous=NORMAL: a committed
transaction is in the WAL file when `append_events` returns, so it survives
the process being killed (SIGKILL included); only a power loss can take the
last commits back. The executive tells a client nothing before its write is
committed (DESIGN §10), and a state change's row is written by `commit` in the
same transaction as the batch holding its state event: after any crash, each
row agrees with its events (`recover_interrupted` then ends what was running,
and brings into line finished rows of files written before this rule).

Threads: every write comes from the executive's one writer thread (and the
start-up recovery), on one connection under `_write_lock`. Reads come from any
thread (the services call them through asyncio.to_thread); each thread gets its
own query-only connection, so a read never waits for a write and sees the last
commit.

One executive per file: `PATH.lock` next to the file is flock()ed while the
store is open. The kernel drops the lock when the process ends however it ends,
so a killed executive never leaves a stale lock, and a second one refuses to
start instead of interleaving writes with the first.

Layout and speed. Events are kept one row per committed batch (every field of
every event in one pickled list; schema.py), not one row per event. Measured on
this 2-core machine (bench/store_events.py, bench/control_flow.py): a row per
event costs about 2.9 us an event with raw executemany and 8.5 us with
sqlite-utils' insert_all, against about 1.2 us an event for the interpreter
itself, so a run of control-flow nodes would take 3.4x to 8x as long as with
the in-memory store; a batch row costs about 0.33 us an event (flatten 0.1,
pickle 0.14, SQLite 0.08), and such a run takes about 1.4x as long. Nothing
else waits on the commit path: WAL checkpoints and a run's final tree are
written by a background thread (maintenance.py).

The parts live beside this module: errors.py (StoreError), event_batches.py
(how a batch row is encoded and read back), file_lock.py (PATH.lock),
opening.py (file checks and migrations), maintenance.py (the background
thread), stored_record.py (records read back). Their public names are
importable from here too, as they were before the split.

Where this goes below sqlite-utils, and why:

- Batch rows are inserted with the connection's `executemany` inside
  `db.atomic()`: `Table.insert` costs about 34 us a call (it rebuilds its SQL
  and inspects the table each time) against 2.3 us, once per batch, and there
  are hundreds of batches a second when skills return quickly.
- Operation rows whose tree has not changed, and final trees, are written with
  a plain UPDATE: `Table.update` first reads the whole row back, tree and all
  (400 KB for a 10,000-node tree).
- The header PRAGMAs (application_id, user_version, auto_vacuum, quick_check,
  wal_autocheckpoint, wal_checkpoint, incremental_vacuum) are plain statements:
  sqlite-utils has no API for them.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import pickle
import sqlite3
import threading
import time
from collections.abc import Callable, Collection, Iterable, Iterator, Mapping, Sequence
from typing import Any, Concatenate, ParamSpec, TypeVar

from btexec.server.events import EventRecord
from btexec.server.replay import replay
from btexec.server.store import file_lock, opening, schema
from btexec.server.store.base import AuditRecord, OperationRecord, TreeRecord
from btexec.server.store.errors import StoreError
from btexec.server.store.event_batches import (
    FIELDS,
    PICKLE_PROTOCOL,
    WIDTH,
    batches,
    decode_events,
    encode_events,
)
from btexec.server.store.maintenance import CHECKPOINT_BYTES, LATE_TREE_DELAY, Background
from btexec.server.store.opening import SQLITE_HEADER
from btexec.server.store.stored_record import StoredRecord, record_from_row
from btexec.v1 import behavior_tree_pb2, executive_pb2
from btexec.v1.enums import OPERATION_ENDS
from google.protobuf import any_pb2
from google.protobuf.message import DecodeError
from sqlite_utils import Database

__all__ = [
    "ACTIVE",
    "CHECKPOINT_BYTES",
    "COMMIT_OVERHEAD",
    "FIELDS",
    "LATE_TREE_DELAY",
    "PICKLE_PROTOCOL",
    "RESTARTED",
    "RESTARTED_MESSAGE",
    "SQLITE_HEADER",
    "TERMINAL",
    "WIDTH",
    "SqliteStore",
    "StoreError",
    "StoredRecord",
    "decode_events",
    "encode_events",
]

ACTIVE = (
    executive_pb2.OPERATION_STATE_RUNNING,
    executive_pb2.OPERATION_STATE_SUSPENDING,
    executive_pb2.OPERATION_STATE_SUSPENDED,
    executive_pb2.OPERATION_STATE_CANCELING,
)
TERMINAL = tuple(sorted(OPERATION_ENDS))  # btexec.v1.enums's, as SQL parameters
RESTARTED = behavior_tree_pb2.FAILURE_REASON_EXECUTIVE_RESTARTED
NO_FAILURE_REASON = behavior_tree_pb2.FAILURE_REASON_UNSPECIFIED
UNSPECIFIED_NODE_STATE = behavior_tree_pb2.NODE_STATE_UNSPECIFIED  # an operation's event
RESTARTED_MESSAGE = "executive restarted"
COMMIT_OVERHEAD = 3 * 4096
"""What a commit adds to the WAL beyond its rows (index, table and header pages)."""
AUDIT_KEEP = 1_000_000
"""Audit entries kept (about 150 bytes each: ~150 MB at most); older ones are dropped, so a
flood of refused calls cannot fill the disk. --keep-for also drops entries older than it."""
AUDIT_TRIM_EVERY = 1000  # appended entries between two trims to AUDIT_KEEP

log = logging.getLogger(__name__)
P = ParamSpec("P")
R = TypeVar("R")


def _serialized(
    method: Callable[Concatenate[SqliteStore, P], R],
) -> Callable[Concatenate[SqliteStore, P], R]:
    """Hold the write lock for the whole method: its writes and the caches it updates."""

    def locked(self: SqliteStore, /, *args: P.args, **kwargs: P.kwargs) -> R:
        with self._write_lock:
            return method(self, *args, **kwargs)

    locked.__name__, locked.__doc__ = method.__name__, method.__doc__
    return locked


def _failure_columns(failure: executive_pb2.NodeFailure | None) -> dict[str, Any]:
    """An operation row's failure: reason and message to query by, the message itself."""
    if failure is None:
        return {"failure_reason": None, "failure_message": None, "failure": None}
    return {
        "failure_reason": failure.failure_reason,
        "failure_message": failure.failure_message,
        "failure": failure.SerializeToString(),
    }


class SqliteStore:
    """The Store protocol on an SQLite file; raises StoreError with a clear message."""

    group_commit = True
    """The writer may append batches of several operations in one transaction (one
    `append_events` call; all or nothing): StoreWriter._commit_group."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = os.fspath(path)
        if not self.path or self.path == ":memory:":
            raise StoreError(f"'{self.path}' is not a file for the record; give a file path")
        self._write_lock = threading.RLock()
        self._local = threading.local()
        self._readers: list[sqlite3.Connection] = []
        self._readers_lock = threading.Lock()
        self._restartable: set[str] = set()  # pruned or deleted here: may be recorded anew
        self._trees: dict[str, behavior_tree_pb2.BehaviorTree] = {}  # the last one written
        self._late_trees: dict[str, behavior_tree_pb2.BehaviorTree] = {}  # final, not yet
        self._late_ready: set[str] = set()  # of those, the ones whose last events are in
        self._last_sequence: dict[str, int] = {}
        self._audit_appended = 0
        self._closed = False
        self._lock_file = file_lock.lock(self.path)
        try:
            self.db = self._open()
        except BaseException:
            self._lock_file.close()
            raise
        self._background = Background(self)

    # -- opening ---------------------------------------------------------------

    def _open(self) -> Database:
        path = self.path
        if os.path.isdir(path):
            raise StoreError(f"{path} is a directory; --db needs a file path")
        opening.check_header(path)
        try:
            conn = sqlite3.connect(path, timeout=10.0, check_same_thread=False)
        except sqlite3.Error as error:
            raise StoreError(f"cannot open the record {path}: {error}") from None
        db = Database(conn, execute_plugins=False)
        try:
            self._prepare(db)
        except sqlite3.Error as error:
            conn.close()
            raise StoreError(opening.explain(path, error)) from None
        except BaseException:
            conn.close()
            raise
        return db

    def _prepare(self, db: Database) -> None:
        path = self.path
        application_id = db.execute("PRAGMA application_id").fetchone()[0]
        version = db.execute("PRAGMA user_version").fetchone()[0]
        tables = set(db.table_names())
        if application_id == 0 and not tables:
            db.execute("PRAGMA auto_vacuum = INCREMENTAL")  # only possible before any table
            db.enable_wal()
            with db.atomic():
                schema.create(db)
                db.execute(f"PRAGMA application_id = {schema.APPLICATION_ID}")
                db.execute(f"PRAGMA user_version = {schema.VERSION}")
        elif application_id != schema.APPLICATION_ID:
            listed = ", ".join(sorted(tables)) or "none"
            raise StoreError(
                f"{path} is an SQLite database but not a btexec record (application_id "
                f"{application_id:#x}, tables: {listed}); pass another --db"
            )
        elif version > schema.VERSION:
            raise StoreError(
                f"{path} was written by a newer btexec (record schema {version}; this one "
                f"knows up to {schema.VERSION}); upgrade btexec or pass another --db"
            )
        else:
            opening.quick_check(db, path)  # before anything is written into it
            db.enable_wal()
            opening.migrate(db, version, path)
            missing = schema.TABLES - set(db.table_names())
            if missing:
                raise StoreError(
                    f"{path} is a damaged btexec record (missing tables: "
                    f"{', '.join(sorted(missing))}); restore it from a backup or pass another --db"
                )
            with db.atomic():  # proves the file is writable before any operation depends on it
                db.execute(f"PRAGMA user_version = {schema.VERSION}")
        if db.journal_mode != "wal":
            raise StoreError(f"{path}: cannot switch the record to WAL mode")
        db.execute("PRAGMA synchronous = NORMAL")
        db.execute("PRAGMA wal_autocheckpoint = 0")  # maintenance.py does it off the commit path

    def _reader(self) -> Database:
        """This thread's query-only connection (reads run on arbitrary threads)."""
        db: Database | None = getattr(self._local, "db", None)
        if db is None:
            if self._closed:
                raise StoreError(f"the record {self.path} is closed")
            conn = sqlite3.connect(self.path, timeout=10.0, check_same_thread=False)
            conn.execute("PRAGMA query_only = ON")
            db = Database(conn, execute_plugins=False)
            with self._readers_lock:
                self._readers.append(conn)
            self._local.db = db
        return db

    @contextlib.contextmanager
    def _writing(self, what: str, size: int = 0) -> Iterator[Database]:
        """The write connection in one transaction of about `size` bytes; SQLite errors
        become StoreError."""
        with self._write_lock:
            if self._closed:
                raise StoreError(f"the record {self.path} is closed")
            try:
                with self.db.atomic():
                    yield self.db
            except sqlite3.Error as error:
                raise StoreError(f"cannot record {what} in {self.path}: {error}") from None
            self._background.wrote(size + COMMIT_OVERHEAD, self.db.conn)

    # -- writes (the writer thread) -----------------------------------------------

    @_serialized
    def save_operation(self, record: OperationRecord) -> None:
        """A row on its own (a created operation): no state event comes with it."""
        self._write_late_trees(record.operation_id)
        row = _RowWrite(self, record)
        with self._writing(f"operation {record.operation_id}", row.size) as db:
            row.write(db)
        row.committed()

    @_serialized
    def _write_late_trees(self, also: str = "", everything: bool = False) -> None:
        """The final trees whose run's last events are committed (or `also`'s, or all)."""
        ready = [
            ident
            for ident in self._late_trees
            if everything or ident == also or ident in self._late_ready
        ]
        if not ready:
            return
        rows = []
        for ident in ready:
            rows.append((self._late_trees.pop(ident).SerializeToString(), ident))
            self._late_ready.discard(ident)
        try:
            with self._writing("final trees", sum(len(row[0]) for row in rows)) as db:
                db.conn.executemany("UPDATE operations SET tree = ? WHERE id = ?", rows)
        except StoreError as error:  # the record keeps the tree without node states
            log.warning("%s", error)

    @_serialized
    def append_events(self, events: Sequence[EventRecord]) -> None:
        if not events:
            return
        rows, size = _batch_rows(events)
        self._write_late_trees()
        with self._writing(f"events of {events[0].operation}", size) as db:
            self._insert_batches(db, rows)
        self._inserted(rows)

    @_serialized
    def commit(self, events: Sequence[EventRecord], row: OperationRecord) -> None:
        """The batch holding a state event and the row saying that state: one transaction,
        so after any crash the row and its events agree."""
        rows, size = _batch_rows(events) if events else ([], 0)
        self._write_late_trees(row.operation_id)
        write = _RowWrite(self, row)
        with self._writing(f"events of operations/{row.operation_id}", size + write.size) as db:
            self._insert_batches(db, rows)
            write.write(db)
        write.committed()
        self._inserted(rows)

    def _insert_batches(self, db: Database, rows: list[_BatchRow]) -> None:
        """Insert batch rows in the caller's transaction, refusing overlaps and gaps."""
        pending: dict[str, int] = {}
        for ident, first, last, *_ in rows:
            known = pending[ident] if ident in pending else self._known_sequence(db, ident)
            if first <= known:
                raise StoreError(
                    f"events {first}..{last} of operations/{ident}: the record already "
                    f"has them up to {known}"
                )
            if first != known + 1 and not (known == 0 and ident in self._restartable):
                # An earlier batch failed: recording later ones would leave a gap, and
                # the executive would show watchers events the record does not have.
                raise StoreError(
                    f"events {first}..{last} of operations/{ident}: the record lacks "
                    f"events {known + 1}..{first - 1} (an earlier write failed)"
                )
            pending[ident] = last
        db.conn.executemany(
            "INSERT INTO event_batches (operation_id, first_sequence, last_sequence, "
            "count, format, data) VALUES (?, ?, ?, ?, ?, ?)",
            rows,
        )

    def _inserted(self, rows: list[_BatchRow]) -> None:
        """After the commit: the caches, and final trees now due (their last events are in)."""
        self._last_sequence.update((row[0], row[2]) for row in rows)
        self._restartable.difference_update(row[0] for row in rows)
        if self._late_trees:
            self._late_ready.update(row[0] for row in rows if row[0] in self._late_trees)
            self._background.soon()

    def _known_sequence(self, db: Database, ident: str) -> int:
        known = self._last_sequence.get(ident)
        if known is None:
            row = db.execute(
                "SELECT max(last_sequence) FROM event_batches WHERE operation_id = ?", [ident]
            ).fetchone()
            known = self._last_sequence[ident] = row[0] or 0
        return known

    @_serialized
    def save_blackboard(
        self, operation_id: str, execution: int, values: Mapping[str, any_pb2.Any]
    ) -> None:
        rows: list[dict[str, Any]] = [
            {
                "operation_id": operation_id,
                "execution": execution,
                "key": key,
                "type_url": value.type_url,
                "value": value.value,
            }
            for key, value in values.items()
        ]
        size = sum(value.ByteSize() for value in values.values())
        with self._writing(f"the blackboard of operation {operation_id}", size) as db:
            db.table("blackboards").delete_where("operation_id = ?", [operation_id])
            if rows:
                db.table("blackboards").insert_all(rows)

    @_serialized
    def delete_operation(self, operation_id: str) -> None:
        with self._writing(f"the deletion of operation {operation_id}") as db:
            _delete(db, [operation_id])
        self._forget([operation_id])

    def announce(self, address: str) -> None:
        """A SQLite record belongs to one executive (its lock file): no fleet to tell."""

    @_serialized
    def recover_interrupted(self) -> list[str]:
        """Fail what was running when the executive died; returns their ids.

        Each gets one operation event (FAILED, FAILURE_REASON_EXECUTIVE_RESTARTED)
        right after its last committed one, so its sequence stays contiguous and a
        watcher resuming after the restart gets the rest and then the end. One
        whose terminal event was committed but not its final row takes the state
        that event says instead. Then every finished row whose last_sequence is not
        its events' (a record written before rows went with their events) is
        brought in line the same way (`_reconcile`).
        """
        marks = ", ".join("?" * len(ACTIVE))
        with self._writing("the recovery of interrupted operations") as db:
            rows = db.execute(
                f"SELECT id, execution FROM operations WHERE state IN ({marks}) "
                "ORDER BY create_time, id",
                ACTIVE,
            ).fetchall()
        interrupted = [(str(ident), int(execution)) for ident, execution in rows]
        for ident, execution in interrupted:
            restarted = executive_pb2.NodeFailure(
                failure_reason=RESTARTED,
                failure_message=RESTARTED_MESSAGE,
            )
            self._end(ident, execution, executive_pb2.OPERATION_STATE_FAILED, restarted)
            self._rebuild_blackboard(ident, execution)
        self._reconcile()
        return [ident for ident, _ in interrupted]

    def _rebuild_blackboard(self, ident: str, execution: int) -> None:
        """An interrupted execution's final blackboard, replayed from its write events:
        exactly what its committed events say (what clients can have been told), where
        the blackboard saved at an execution's end never came. It reads the
        operation's events once, at the restart only."""
        events = (event for event in self.events(ident) if event.execution == execution)
        self.save_blackboard(ident, execution, replay(events).values)

    def _reconcile(self) -> None:
        """Finished rows that claim another last event than the record's: the row is
        taken from a terminal last event, or its end is appended as a terminal event."""
        terminal = ", ".join("?" * len(TERMINAL))
        with self._writing("the check of finished operations") as db:
            rows = db.execute(
                "SELECT id, execution, state, failure, last_sequence, (SELECT b.last_sequence "
                "FROM event_batches b WHERE b.operation_id = operations.id "
                f"ORDER BY b.first_sequence DESC LIMIT 1) FROM operations WHERE state IN "
                f"({terminal})",
                TERMINAL,
            ).fetchall()
        for ident, execution, state, failure, claimed, stored in rows:
            if claimed == (stored or 0):
                continue
            log.warning(
                "operation %s: its row ends at event %s, the record's events at %s; made to agree",
                ident,
                claimed,
                stored or 0,
            )
            parsed = executive_pb2.NodeFailure.FromString(failure) if failure else None
            self._end(str(ident), int(execution), int(state), parsed, row_failure_wins=True)

    def _end(
        self,
        ident: str,
        execution: int,
        state: int,
        failure: executive_pb2.NodeFailure | None,
        row_failure_wins: bool = False,
    ) -> None:
        """Row and events agree on the operation's end: a committed terminal last event
        wins, otherwise one saying `state` (and `failure`) is appended; one transaction.
        With `row_failure_wins`, a last event that says the same state keeps the row's
        failure (it names the node, the event only the reason)."""
        with self._writing(f"the recovery of operation {ident}") as db:
            self._last_sequence.pop(ident, None)
            last = self._last_event(db, ident)
            if last is not None and last.operation_state in TERMINAL:
                event = last
                same = row_failure_wins and last.operation_state == state
                failure = failure if same else None
                if not same and event.operation_state == executive_pb2.OPERATION_STATE_FAILED:
                    failure = executive_pb2.NodeFailure(
                        failure_reason=event.failure_reason,
                        failure_message=event.failure_message,
                    )
            else:
                event = EventRecord(
                    f"operations/{ident}",
                    self._known_sequence(db, ident) + 1,
                    execution,
                    "",
                    0,
                    "",
                    UNSPECIFIED_NODE_STATE,
                    UNSPECIFIED_NODE_STATE,
                    failure.failure_reason if failure is not None else NO_FAILURE_REASON,
                    failure.failure_message if failure is not None else "",
                    time.time_ns(),
                    executive_pb2.OperationState.ValueType(state),
                )
                db.table("event_batches").insert(
                    {
                        "operation_id": ident,
                        "first_sequence": event.sequence,
                        "last_sequence": event.sequence,
                        "count": 1,
                        "format": schema.EVENTS_FORMAT,
                        "data": encode_events([event]),
                    }
                )
            db.table("operations").update(
                ident,
                {
                    "state": event.operation_state,
                    "end_time": event.time_ns / 1e9,
                    "last_sequence": event.sequence,
                    **_failure_columns(failure),
                },
            )
        self._last_sequence[ident] = event.sequence

    def _last_event(self, db: Database, ident: str) -> EventRecord | None:
        row = db.execute(
            "SELECT count, format, data FROM event_batches WHERE operation_id = ? "
            "ORDER BY first_sequence DESC LIMIT 1",
            [ident],
        ).fetchone()
        if row is None or row[1] != schema.EVENTS_FORMAT:
            return None
        return decode_events(f"operations/{ident}", row[2], row[0])[-1]

    @_serialized
    def prune(
        self,
        keep_operations: int = 0,
        keep_seconds: float = 0.0,
        protect: Collection[str] = (),
        limit: int = 0,
    ) -> list[str]:
        """Delete finished operations beyond the newest `keep_operations` or ended more
        than `keep_seconds` ago (0 = no limit), oldest first; returns their ids.

        Never touches an operation that is not finished or is in `protect`. Deletes at
        most `limit` (0: all) in one transaction: with a batch row per event batch an
        operation is a handful of rows, so a call of 100 takes milliseconds, and the
        executive calls again (after whatever it queued meanwhile) while a call
        returns a full `limit`.
        """
        if keep_operations <= 0 and keep_seconds <= 0:
            return []
        conditions = []
        parameters: list[Any] = list(TERMINAL)
        if keep_operations > 0:
            conditions.append(
                "id NOT IN (SELECT id FROM operations ORDER BY create_time DESC, id DESC LIMIT ?)"
            )
            parameters.append(keep_operations)
        if keep_seconds > 0:
            conditions.append("end_time < ?")
            parameters.append(time.time() - keep_seconds)
        spared = ""
        if protect:
            spared = f"AND id NOT IN ({', '.join('?' * len(protect))}) "
            parameters += list(protect)
        parameters.append(limit if limit > 0 else -1)
        with self._writing("the pruning of finished operations") as db:
            rows = db.execute(
                f"SELECT id FROM operations WHERE state IN ({', '.join('?' * len(TERMINAL))}) "
                f"AND ({' OR '.join(conditions)}) {spared}ORDER BY create_time, id LIMIT ?",
                parameters,
            ).fetchall()
            doomed = [str(row[0]) for row in rows]
            if doomed:
                _delete(db, doomed)
        self._forget(doomed)
        if doomed:
            with contextlib.suppress(sqlite3.Error):
                self.db.execute("PRAGMA incremental_vacuum")  # give the pages back to the disk
        return doomed

    def _forget(self, idents: Iterable[str]) -> None:
        for ident in idents:
            self._restartable.add(ident)
            self._trees.pop(ident, None)
            self._late_trees.pop(ident, None)
            self._late_ready.discard(ident)
            self._last_sequence.pop(ident, None)

    # -- reads (any thread) ---------------------------------------------------------

    def get_operation(self, operation_id: str) -> OperationRecord | None:
        rows = self._read(
            "operations", f"operation {operation_id}", where="id = ?", where_args=[operation_id]
        )
        return record_from_row(self.path, rows[0]) if rows else None

    def list_operations(
        self,
        states: Iterable[int] = (),
        limit: int = 100,
        after_id: str = "",
        creator: str | None = None,
    ) -> list[OperationRecord]:
        wanted = sorted(set(states))
        conditions = []
        parameters: list[Any] = []
        if wanted:
            conditions.append(f"state IN ({', '.join('?' * len(wanted))})")
            parameters += wanted
        if creator is not None:
            conditions.append("creator = ?")
            parameters.append(creator)
        if after_id:
            conditions.append(
                "(create_time, id) > (SELECT create_time, id FROM operations WHERE id = ?)"
            )
            parameters.append(after_id)
        rows = self._read(
            "operations",
            "the list of operations",
            where=" AND ".join(conditions) or None,
            where_args=parameters,
            order_by="create_time, id",
            limit=limit,
        )
        return [record_from_row(self.path, row) for row in rows]

    @_serialized
    def append_audit(self, entries: Sequence[AuditRecord]) -> None:
        """One transaction for the entries (their seq is the table's); every AUDIT_TRIM_EVERY
        entries, those beyond the newest AUDIT_KEEP go (a range delete on the key)."""
        if not entries:
            return
        rows = [entry[1:] for entry in entries]
        self._audit_appended += len(entries)
        trim = self._audit_appended >= AUDIT_TRIM_EVERY
        with self._writing("audit entries", sum(len(str(row)) for row in rows)) as db:
            db.conn.executemany(
                "INSERT INTO audit (time, principal, role, rpc, operation, code, message) "
                "VALUES (?, ?, ?, ?, ?, ?, ?)",
                rows,
            )
            if trim:
                db.execute(
                    "DELETE FROM audit WHERE seq <= (SELECT max(seq) FROM audit) - ?",
                    [AUDIT_KEEP],
                )
        if trim:
            self._audit_appended = 0

    @_serialized
    def prune_audit(self, keep_seconds: float) -> None:
        if keep_seconds <= 0:
            return
        with self._writing("the pruning of audit entries") as db:
            db.execute("DELETE FROM audit WHERE time < ?", [time.time() - keep_seconds])

    def audit_entries(
        self, principal: str = "", since: float = 0.0, limit: int = 100, after_seq: int = 0
    ) -> list[AuditRecord]:
        conditions = ["seq > ?"]
        parameters: list[Any] = [after_seq]
        if principal:
            conditions.append("principal = ?")
            parameters.append(principal)
        if since:
            conditions.append("time >= ?")
            parameters.append(since)
        rows = self._read(
            "audit",
            "the audit entries",
            where=" AND ".join(conditions),
            where_args=parameters,
            order_by="seq",
            limit=limit,
        )
        return [AuditRecord(**row) for row in rows]

    def events(self, operation_id: str, after_sequence: int = 0) -> list[EventRecord]:
        rows = self._read(
            "event_batches",
            f"the events of operation {operation_id}",
            where="operation_id = ? AND last_sequence > ?",
            where_args=[operation_id, after_sequence],
            order_by="first_sequence",
            select="first_sequence, count, format, data",
        )
        name = f"operations/{operation_id}"
        events: list[EventRecord] = []
        for row in rows:
            if row["format"] != schema.EVENTS_FORMAT:
                raise StoreError(
                    f"events of {name} are in format {row['format']}, which this btexec cannot read"
                )
            batch = decode_events(name, row["data"], row["count"])
            skip = max(0, after_sequence - row["first_sequence"] + 1)
            events.extend(batch[skip:] if skip else batch)
        return events

    def save_tree(self, record: TreeRecord) -> None:
        data = record.tree.SerializeToString(deterministic=True)
        with self._writing(f"registered tree {record.tree_id}", len(data)) as db:
            db.execute(
                "INSERT OR REPLACE INTO trees (id, tree, register_time) VALUES (?, ?, ?)",
                [record.tree_id, data, record.register_time],
            )

    def delete_tree(self, tree_id: str) -> None:
        with self._writing(f"the deletion of registered tree {tree_id}") as db:
            db.execute("DELETE FROM trees WHERE id = ?", [tree_id])

    def trees(self) -> list[TreeRecord]:
        rows = self._read("trees", "the registered trees", order_by="id")
        records = []
        for row in rows:
            tree = behavior_tree_pb2.BehaviorTree()
            try:
                tree.ParseFromString(row["tree"])
            except DecodeError as error:
                raise StoreError(
                    f"registered tree {row['id']} in {self.path} cannot be read: {error}"
                ) from None
            records.append(TreeRecord(row["id"], tree, row["register_time"]))
        return records

    def blackboard(self, operation_id: str) -> dict[str, any_pb2.Any]:
        rows = self._read(
            "blackboards",
            f"the blackboard of operation {operation_id}",
            where="operation_id = ?",
            where_args=[operation_id],
            order_by="key",
            select="key, type_url, value",
        )
        return {
            row["key"]: any_pb2.Any(type_url=row["type_url"], value=row["value"]) for row in rows
        }

    def _read(self, table: str, what: str, **query: Any) -> list[dict[str, Any]]:
        """Rows through sqlite-utils on this thread's connection; errors name the file."""
        try:
            return list(self._reader().table(table).rows_where(**query))
        except sqlite3.Error as error:
            raise StoreError(f"cannot read {what} from {self.path}: {error}") from None

    def close(self) -> None:
        self._background.close()  # first: it may be waiting for the write lock
        with self._write_lock:
            if self._closed:
                return
            self._write_late_trees(everything=True)
            self._closed = True
            with self._readers_lock:
                readers, self._readers = self._readers, []
            for conn in readers:
                conn.close()
            self.db.close()  # the last connection: SQLite checkpoints and removes the WAL
            self._lock_file.close()


def _delete(db: Database, idents: Sequence[str]) -> None:
    marks = ", ".join("?" * len(idents))
    for table in ("event_batches", "blackboards"):
        db.table(table).delete_where(f"operation_id IN ({marks})", idents)
    db.table("operations").delete_where(f"id IN ({marks})", idents)


_BatchRow = tuple[str, int, int, int, int, bytes]


def _batch_rows(events: Sequence[EventRecord]) -> tuple[list[_BatchRow], int]:
    """Each operation's run of events as one event_batches row; and their size."""
    rows: list[_BatchRow] = []
    for name, flat in batches(events):
        ident = name.removeprefix("operations/")
        count = len(flat) // WIDTH
        first, last = flat[1], flat[-WIDTH + 1]
        if last - first + 1 != count:  # the EventLog numbers them one by one
            raise StoreError(f"events {first}..{last} of {name} are not contiguous")
        data = pickle.dumps(flat, PICKLE_PROTOCOL)
        rows.append((ident, first, last, count, schema.EVENTS_FORMAT, data))
    return rows, sum(len(row[5]) for row in rows)


class _RowWrite:
    """One operation row written inside a transaction, and the store's caches after it.

    The executive passes the same tree object until a run ends, then one with the node
    states: a tree is serialized and written only when it is a new one, and that final
    one only once the run's last events are committed (maintenance.py writes it).
    """

    def __init__(self, store: SqliteStore, record: OperationRecord) -> None:
        self.store = store
        self.record = record
        ident = record.operation_id
        self.unchanged = store._trees.get(ident) is record.tree
        self.late = not self.unchanged and record.state in TERMINAL and ident in store._trees
        self.data = b"" if self.unchanged or self.late else record.tree.SerializeToString()
        self.size = len(self.data)
        self.updated = False

    def write(self, db: Database) -> None:
        record = self.record
        row: dict[str, Any] = {
            "id": record.operation_id,
            "tree_name": record.tree.name,
            "state": record.state,
            "create_time": record.create_time,
            "start_time": record.start_time,
            "end_time": record.end_time,
            "execution": record.execution,
            "last_sequence": record.last_sequence,
            **_failure_columns(record.failure),
            "blackboard_keys": json.dumps(record.blackboard_keys),
            "creator": record.creator,
        }
        if self.unchanged or self.late:  # sqlite-utils' update() would read the whole row
            columns = [column for column in row if column != "id"]
            cursor = db.execute(
                f"UPDATE operations SET {', '.join(f'{c} = ?' for c in columns)} WHERE id = ?",
                [*(row[c] for c in columns), record.operation_id],
            )
            self.updated = cursor.rowcount == 1
        if not self.updated:
            row["tree"] = self.data or record.tree.SerializeToString()
            db.table("operations").insert(row, replace=True)

    def committed(self) -> None:
        store, ident, tree = self.store, self.record.operation_id, self.record.tree
        if self.record.state in TERMINAL:
            store._trees.pop(ident, None)
        else:
            store._trees[ident] = tree
        if self.late and self.updated:
            store._late_trees[ident] = tree

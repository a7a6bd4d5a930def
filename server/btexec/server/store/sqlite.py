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

The parts live beside this module: sql_store.py (what this record shares with
the PostgreSQL one: recovery, blackboards, retention, audit, trees, reads),
sql_rows.py (how rows are encoded), errors.py (StoreError), event_batches.py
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
import logging
import os
import sqlite3
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import Any, Concatenate, ParamSpec, TypeVar

from btexec.server.events import EventRecord
from btexec.server.store import file_lock, opening, schema
from btexec.server.store.base import OperationRecord
from btexec.server.store.errors import StoreError
from btexec.server.store.event_batches import FIELDS, PICKLE_PROTOCOL, WIDTH
from btexec.server.store.event_batches import decode_events as decode_events
from btexec.server.store.event_batches import encode_events as encode_events
from btexec.server.store.maintenance import CHECKPOINT_BYTES, LATE_TREE_DELAY, Background
from btexec.server.store.opening import SQLITE_HEADER
from btexec.server.store.sql_dialect import SQLITE
from btexec.server.store.sql_rows import (
    ACTIVE,
    AUDIT_KEEP,
    AUDIT_TRIM_EVERY,
    RESTARTED,
    RESTARTED_MESSAGE,
    TERMINAL,
    BatchRow,
    batch_rows,
    operation_values,
)
from btexec.server.store.sql_store import RowWrite, SqlStore
from btexec.server.store.stored_record import StoredRecord
from btexec.v1 import behavior_tree_pb2
from sqlite_utils import Database

__all__ = [
    "ACTIVE",
    "AUDIT_KEEP",
    "AUDIT_TRIM_EVERY",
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

COMMIT_OVERHEAD = 3 * 4096
"""What a commit adds to the WAL beyond its rows (index, table and header pages)."""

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


class SqliteStore(SqlStore[Database]):
    """The Store protocol on an SQLite file; raises StoreError with a clear message.

    What it shares with the PostgreSQL record is in sql_store.py; here are the file, its
    connections, the commit path and the late final trees."""

    dialect = SQLITE
    group_commit = True
    """The writer may append batches of several operations in one transaction (one
    `append_events` call; all or nothing): StoreWriter._commit_group."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        super().__init__(scope={})  # the file is one executive's: every row is this store's
        self.path = os.fspath(path)
        if not self.path or self.path == ":memory:":
            raise StoreError(f"'{self.path}' is not a file for the record; give a file path")
        self._local = threading.local()
        self._readers: list[sqlite3.Connection] = []
        self._readers_lock = threading.Lock()
        self._late_trees: dict[str, behavior_tree_pb2.BehaviorTree] = {}  # final, not yet
        self._late_ready: set[str] = set()  # of those, the ones whose last events are in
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

    def _reader(self) -> sqlite3.Connection:
        """This thread's query-only connection (reads run on arbitrary threads)."""
        conn: sqlite3.Connection | None = getattr(self._local, "conn", None)
        if conn is None:
            if self._closed:
                raise StoreError(f"the record {self.path} is closed")
            conn = sqlite3.connect(self.path, timeout=10.0, check_same_thread=False)
            conn.execute("PRAGMA query_only = ON")
            with self._readers_lock:
                self._readers.append(conn)
            self._local.conn = conn
        return conn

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

    # -- what the shared half (sql_store.py) asks of the file ------------------------

    def _write(
        self,
        what: str,
        work: Callable[[Database], R],
        *,
        size: int = 0,
        **_: object,  # always one transaction (SQLite has no round trips to save); no outage
    ) -> R:
        """`work` in one transaction of about `size` bytes (for the WAL's checkpoints)."""
        with self._writing(what, size) as db:
            return work(db)

    def _read(self, what: str, query: str, parameters: Sequence[Any]) -> list[dict[str, Any]]:
        """Rows on this thread's connection; errors name the file."""
        try:
            cursor = self._reader().execute(query, parameters)
            names = [column[0] for column in cursor.description]
            return [dict(zip(names, row, strict=True)) for row in cursor]
        except sqlite3.Error as error:
            raise StoreError(f"cannot read {what} from {self.path}: {error}") from None

    def _execute_many(self, conn: Database, query: str, rows: Sequence[Sequence[Any]]) -> None:
        conn.conn.executemany(query, rows)

    def _trim_audit(self, conn: Database, keep: int) -> None:
        """A range delete on the key: the file holds one executive's entries."""
        conn.execute("DELETE FROM audit WHERE seq <= (SELECT max(seq) FROM audit) - ?", [keep])

    def _audit_bound(self) -> tuple[int, int]:
        return AUDIT_KEEP, AUDIT_TRIM_EVERY  # this module's names (a test lowers them)

    def _pruned(self, doomed: Sequence[str]) -> None:
        with contextlib.suppress(sqlite3.Error):
            self.db.execute("PRAGMA incremental_vacuum")  # give the pages back to the disk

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
        rows, size = batch_rows(events)
        self._write_late_trees()
        with self._writing(f"events of {events[0].operation}", size) as db:
            self._insert_batches(db, rows)
        self._inserted(rows)

    @_serialized
    def commit(self, events: Sequence[EventRecord], row: OperationRecord) -> None:
        """The batch holding a state event and the row saying that state: one transaction,
        so after any crash the row and its events agree."""
        self._commit_rows(events, [row], f"events of operations/{row.operation_id}")

    @_serialized
    def commit_group(
        self, commits: Sequence[tuple[Sequence[EventRecord], OperationRecord | None]]
    ) -> None:
        """Every batch and row of the group in one transaction (Store.commit_group): under
        load the writer found hundreds of batches queued, and a transaction each (with the
        GIL to win back from a busy loop for each) kept events waiting for the record."""
        events = [event for batch, _ in commits for event in batch]
        records = [row for _, row in commits if row is not None]
        self._commit_rows(events, records, f"events of {len(commits)} batches")

    def _commit_rows(
        self, events: Sequence[EventRecord], records: Sequence[OperationRecord], what: str
    ) -> None:
        """Events and operation rows in one transaction, then the caches (under the lock)."""
        rows, size = batch_rows(events) if events else ([], 0)
        for record in records:
            self._write_late_trees(record.operation_id)
        writes = [_RowWrite(self, record) for record in records]
        with self._writing(what, size + sum(write.size for write in writes)) as db:
            self._insert_batches(db, rows)
            for write in writes:
                write.write(db)
        for write in writes:
            write.committed()
        self._inserted(rows)

    def _insert_batches(self, db: Database, rows: list[BatchRow]) -> None:
        """Insert batch rows in the caller's transaction, refusing overlaps and gaps."""
        db.conn.executemany(
            "INSERT INTO event_batches (operation_id, first_sequence, last_sequence, "
            "count, format, data) VALUES (?, ?, ?, ?, ?, ?)",
            self._new_batches(db, rows),
        )

    def _inserted(self, rows: list[BatchRow]) -> None:
        """After the commit: the caches, and final trees now due (their last events are in)."""
        super()._inserted(rows)
        if self._late_trees:
            self._late_ready.update(row[0] for row in rows if row[0] in self._late_trees)
            self._background.soon()

    def _forget(self, idents: Iterable[str]) -> None:
        idents = list(idents)
        super()._forget(idents)
        for ident in idents:
            self._late_trees.pop(ident, None)
            self._late_ready.discard(ident)

    def announce(self, address: str) -> None:
        """A SQLite record belongs to one executive (its lock file): no fleet to tell."""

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


class _RowWrite(RowWrite):
    """One operation row written inside a transaction, and the store's caches after it.

    The executive passes the same tree object until a run ends, then one with the node
    states: a tree is serialized and written only when it is a new one, and that final
    one only once the run's last events are committed (maintenance.py writes it).
    """

    def __init__(self, store: SqliteStore, record: OperationRecord) -> None:
        super().__init__(store, record)
        self.late_trees = store._late_trees
        ident = record.operation_id
        self.late = not self.unchanged and record.state in TERMINAL and ident in store._trees
        self.data = b"" if self.unchanged or self.late else record.tree.SerializeToString()
        self.size = len(self.data)
        self.updated = False

    def write(self, db: Database) -> None:
        record = self.record
        row: dict[str, Any] = {"id": record.operation_id, **operation_values(record)}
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
        super().committed()
        if self.late and self.updated:
            self.late_trees[self.record.operation_id] = self.record.tree

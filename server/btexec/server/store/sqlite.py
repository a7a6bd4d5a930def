"""The durable record: operations, events and blackboards in one SQLite file (DESIGN §8).

Written through sqlite-utils, WAL mode, synchronous=NORMAL: a committed
transaction is in the WAL file when `append_events` returns, so it survives
the process being killed (SIGKILL included); only a power loss can take the
last commits back. The executive tells a client nothing before its write is
committed (DESIGN §10), and a state change's row is written by `commit` in the
same transaction as the batch holding its state event: after any crash, each
row agrees with its events (`recover_interrupted` then ends what was running,
and brings into line finished rows of files written before this rule).

Threads: every write comes from the record's one writer (the writer process's
store, writer_process.py, or the executive's writer thread) and the start-up
recovery, each on its one connection under `_write_lock`. Reads come from any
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

- A group's writes (batches, operation rows, final trees, blackboards) are one
  statement of plain SQL (sqlite_group.py); when that cannot be, batch rows,
  blackboards and audit entries are plain multi-row INSERT statements inside
  `db.atomic()` (`_insert_rows`), and operation rows a plain UPDATE ... FROM
  VALUES and INSERT OR REPLACE (`_write_rows`). `Table.insert` costs about 34 us
  a call (it rebuilds its SQL and inspects the table each time, five statements)
  against 2.3 us, there are hundreds of batches a second when skills return
  quickly, and every statement costs the writer thread the GIL, won back from
  the busy loop.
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
from collections.abc import Callable, Collection, Iterable, Iterator, Mapping, Sequence
from typing import Any, Concatenate, ParamSpec, TypeVar

from btexec.server.events import EventRecord
from btexec.server.store import file_lock, opening, schema, sqlite_group
from btexec.server.store.base import BlackboardSave, OperationRecord
from btexec.server.store.errors import StoreError
from btexec.server.store.event_batches import FIELDS, PICKLE_PROTOCOL, WIDTH
from btexec.server.store.event_batches import decode_events as decode_events
from btexec.server.store.event_batches import encode_events as encode_events
from btexec.server.store.maintenance import (
    CHECKPOINT_BYTES,
    LATE_TREE_DELAY,
    Background,
    wal_size_limit,
)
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

_INSERT_BATCH = (
    "INSERT INTO event_batches (operation_id, first_sequence, last_sequence, count, format, "
    "data) VALUES (?, ?, ?, ?, ?, ?)"
)


def _insert_rows(conn: sqlite3.Connection, insert: str, rows: Sequence[Sequence[Any]]) -> None:
    """Rows of `insert` ('INSERT ... VALUES (?, ...)') in as few statements as the
    parameter limit allows, not one each: `executemany` steps once per row, and each step
    lets go of the GIL and then waits to win it back from the busy event loop (up to its 5
    ms switch interval). Under the 30 x 1 load the writer's groups took ~5x their CPU time
    in wall time, at ~14 statements per operation (instrumented bench/load.py)."""
    if not rows:
        return
    marks = insert[insert.rindex("(") :]
    for chunk in sqlite_group.chunks(rows):
        query = insert if len(chunk) == 1 else insert + f", {marks}" * (len(chunk) - 1)
        conn.execute(query, [value for row in chunk for value in row])


def _write_rows(conn: sqlite3.Connection, writes: Sequence[_RowWrite]) -> None:
    """Operation rows in the caller's transaction, in three statements however many:
    those that are UPDATEs in one (whichever finds no row is written whole after), the
    whole rows in one INSERT OR REPLACE. The caller writes the rows an operation's later
    rows update (its created row) in an earlier call."""
    updates = [write for write in writes if write.updates]
    if updates:
        rows = [write.row(whole=False) for write in updates]
        names = list(rows[0])
        found = _update_rows(conn, "operations", names, [list(row.values()) for row in rows])
        for write in updates:
            write.updated = write.record.operation_id in found
    whole = [write.row(whole=True) for write in writes if not write.updates or not write.updated]
    if whole:
        names = list(whole[0])
        insert = (
            f"INSERT OR REPLACE INTO operations ({', '.join(names)}) "
            f"VALUES ({', '.join('?' * len(names))})"
        )
        _insert_rows(conn, insert, [list(row.values()) for row in whole])


def _update_rows(
    conn: sqlite3.Connection, table: str, names: Sequence[str], rows: Sequence[Sequence[Any]]
) -> set[str]:
    """UPDATE `table` rows by id (`names[0]`, each row's first value) with the other
    columns, in as few statements as the parameter limit allows; the ids found."""
    sets = ", ".join(f"{name} = v.column{i + 1}" for i, name in enumerate(names) if i)
    marks = f"({', '.join('?' * len(names))})"
    found: set[str] = set()
    for chunk in sqlite_group.chunks(rows):
        cursor = conn.execute(
            f"UPDATE {table} SET {sets} FROM (VALUES {', '.join([marks] * len(chunk))}) AS v "
            f"WHERE {table}.{names[0]} = v.column1 RETURNING {table}.{names[0]}",
            [value for row in chunk for value in row],
        )
        found.update(str(row[0]) for row in cursor.fetchall())
    return found


LATE_TREES_INLINE = 64 * 1024
"""Final trees due, up to this many bytes in all, are written in the transaction of the write
that finds them due rather than in one of their own: each transaction costs the writer
thread the GIL, won back from the busy loop, for each of its statements (under the 30 x 1
load it was one more transaction per operation). Larger ones keep their own."""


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
    `append_events` call; all or nothing): WriteRunner._commit_group."""

    def __init__(
        self, path: str | os.PathLike[str], *, prepared: bool = False, writer_process: bool = True
    ) -> None:
        """`prepared`: the record writer process's store (writer_child.py), for a file its
        executive has already opened, locked, checked and migrated: it only connects.
        `writer_process=False`: the executive's writes stay in its own process, on the
        writer thread (where a test can patch this store's methods)."""
        super().__init__(scope={})  # the file is one executive's: every row is this store's
        self._writer_process = writer_process and not prepared
        self.path = os.fspath(path)
        if not self.path or self.path == ":memory:":
            raise StoreError(f"'{self.path}' is not a file for the record; give a file path")
        self._local = threading.local()
        self._readers: list[sqlite3.Connection] = []
        self._readers_lock = threading.Lock()
        self._late_trees: dict[str, behavior_tree_pb2.BehaviorTree] = {}  # final, not yet
        self._late_ready: set[str] = set()  # of those, the ones whose last events are in
        self._closed = False
        self._lock_file = None if prepared else file_lock.lock(self.path)
        try:
            self.db = self._open(prepared)
        except BaseException:
            if self._lock_file is not None:
                self._lock_file.close()
            raise
        self._background = Background(self)

    def process_writer(self) -> str | None:
        """The file a record writer process may open for this store's writes
        (writer_process.py): this store's own. None for a subclass (a test's), whose own
        methods must do the writes, or one opened with writer_process=False."""
        return self.path if self._writer_process and type(self) is SqliteStore else None

    # -- opening ---------------------------------------------------------------

    def _open(self, prepared: bool = False) -> Database:
        path = self.path
        if os.path.isdir(path):
            raise StoreError(f"{path} is a directory; --db needs a file path")
        if not prepared:
            opening.check_header(path)
        try:
            conn = sqlite3.connect(path, timeout=10.0, check_same_thread=False)
        except sqlite3.Error as error:
            raise StoreError(f"cannot open the record {path}: {error}") from None
        db = Database(conn, execute_plugins=False)
        try:
            if prepared:
                if db.journal_mode != "wal":
                    raise StoreError(f"{path} is not in WAL mode: it was not opened by btexec")
                self._connect(db)
            else:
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
            db.execute(f"PRAGMA page_size = {schema.PAGE_BYTES}")  # both before any table
            db.execute("PRAGMA auto_vacuum = INCREMENTAL")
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
        self._connect(db)

    def _connect(self, db: Database) -> None:
        """The write connection's settings, on a file already in WAL mode."""
        db.execute("PRAGMA synchronous = NORMAL")
        # Autocommit: a group's one statement is its own transaction (sqlite_group.py);
        # every other write opens its own with db.atomic() (BEGIN ... COMMIT).
        db.conn.isolation_level = None
        sqlite_group.install(db.conn)
        db.execute("PRAGMA wal_autocheckpoint = 0")  # maintenance.py does it off the commit path
        db.execute(f"PRAGMA journal_size_limit = {wal_size_limit()}")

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
        _insert_rows(conn.conn, query, rows)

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
        self._commit_rows([], [], f"operation {record.operation_id}", created=[record])

    @_serialized
    def _write_late_trees(self, also: Collection[str] = (), everything: bool = False) -> None:
        """The final trees whose run's last events are committed (or `also`'s, or all), in
        a transaction of their own."""
        self._write_trees(self._take_late_trees(also, everything))

    def _write_trees(self, late: list[tuple[str, behavior_tree_pb2.BehaviorTree, bytes]]) -> None:
        """Final trees taken from the queue, in a transaction of their own."""
        if not late:
            return
        try:
            with self._writing("final trees", sum(len(data) for _, _, data in late)) as db:
                _update_rows(db.conn, "operations", ("id", "tree"), [(i, d) for i, _, d in late])
        except StoreError as error:  # the record keeps the tree without node states
            log.warning("%s", error)

    def _take_late_trees(
        self, also: Collection[str] = (), everything: bool = False
    ) -> list[tuple[str, behavior_tree_pb2.BehaviorTree, bytes]]:
        """Take the final trees due (or `also`'s, or all) out of the queue, serialized."""
        ready = [
            ident
            for ident in self._late_trees
            if everything or ident in also or ident in self._late_ready
        ]
        late = []
        for ident in ready:
            tree = self._late_trees.pop(ident)
            late.append((ident, tree, tree.SerializeToString()))
            self._late_ready.discard(ident)
        return late

    @_serialized
    def append_events(self, events: Sequence[EventRecord]) -> None:
        if events:
            self._commit_rows(events, [], f"events of {events[0].operation}")

    @_serialized
    def commit(self, events: Sequence[EventRecord], row: OperationRecord) -> None:
        """The batch holding a state event and the row saying that state: one transaction,
        so after any crash the row and its events agree."""
        self._commit_rows(events, [row], f"events of operations/{row.operation_id}")

    @_serialized
    def commit_group(
        self,
        commits: Sequence[tuple[Sequence[EventRecord], OperationRecord | None]],
        created: Sequence[OperationRecord] = (),
        blackboards: Sequence[BlackboardSave] = (),
    ) -> None:
        """Every created row, batch, row and blackboard of the group in one transaction
        (Store.commit_group): under load the writer found hundreds of batches queued, and
        a transaction each (with the GIL to win back from a busy loop for each statement)
        kept events waiting for the record."""
        events = [event for batch, _ in commits for event in batch]
        records = [row for _, row in commits if row is not None]
        what = f"events of {len(commits)} batches" if commits else "operations"
        self._commit_rows(events, records, what, created, blackboards)

    def _commit_rows(
        self,
        events: Sequence[EventRecord],
        records: Sequence[OperationRecord],
        what: str,
        created: Sequence[OperationRecord] = (),
        blackboards: Sequence[BlackboardSave] = (),
    ) -> None:
        """Created rows, events, operation rows and blackboards in one transaction, then
        the caches (under the lock)."""
        rows, size = batch_rows(events) if events else ([], 0)
        # Final trees due, and those of these operations (before their new rows), first.
        late = self._take_late_trees({record.operation_id for record in (*created, *records)})
        if sum(len(data) for _, _, data in late) > LATE_TREES_INLINE:
            self._write_trees(late)
            late = []
        earlier = {record.operation_id: record.tree for record in created}
        new = [_RowWrite(self, record) for record in created]
        writes = [_RowWrite(self, record, earlier) for record in records]
        boards, board_size = self._blackboards_write(blackboards) if blackboards else (None, 0)
        size += sum(write.size for write in (*new, *writes)) + board_size
        size += sum(len(data) for _, _, data in late)
        try:
            if not self._in_one_statement(what, size, late, new, rows, writes, blackboards):
                with self._writing(what, size) as db:
                    if late:
                        trees = [(ident, data) for ident, _, data in late]
                        _update_rows(db.conn, "operations", ("id", "tree"), trees)
                    _write_rows(db.conn, new)
                    self._insert_batches(db, rows)
                    _write_rows(db.conn, writes)
                    if boards is not None:
                        boards(db)
        except BaseException:
            for ident, tree, _ in late:  # due still: the next write takes them
                self._late_trees.setdefault(ident, tree)
                self._late_ready.add(ident)
            raise
        for write in (*new, *writes):
            write.committed()
        self._inserted(rows)

    def _in_one_statement(
        self,
        what: str,
        size: int,
        late: list[tuple[str, behavior_tree_pb2.BehaviorTree, bytes]],
        new: list[_RowWrite],
        rows: list[BatchRow],
        writes: list[_RowWrite],
        blackboards: Sequence[BlackboardSave],
    ) -> bool:
        """The writes of _commit_rows as one statement (sqlite_group.py), in the same
        order; False, with nothing written, when they do not fit one, a batch cannot be
        checked here, or one of the statement's own checks refuses them (an UPDATE finding
        no row, a first batch not following the record): the caller then writes them the
        long way, in several, whose checks say what is wrong."""
        group = sqlite_group.GroupWrites()
        for ident, _, data in late:
            group.add(sqlite_group.TREE, (ident, data))
        for write in new:
            group.add_row(write.updates, write.row(whole=not write.updates))
        batches = self._checked_batches(rows)
        if batches is None:
            return False
        for kind, batch in batches:
            group.add(kind, batch)
        for write in writes:
            group.add_row(write.updates, write.row(whole=not write.updates))
        group.add_blackboards(blackboards)
        if not group.one_statement:
            return False
        with self._write_lock:
            if self._closed:
                raise StoreError(f"the record {self.path} is closed")
            try:
                group.execute(self.db.conn)
            except sqlite3.IntegrityError as error:
                if sqlite_group.REFUSED in str(error):
                    return False
                raise StoreError(f"cannot record {what} in {self.path}: {error}") from None
            except sqlite3.Error as error:
                raise StoreError(f"cannot record {what} in {self.path}: {error}") from None
            self._background.wrote(size + COMMIT_OVERHEAD, self.db.conn)
        for write in (*new, *writes):
            write.updated = write.updates  # each UPDATE found its row, or none was made
        return True

    def _checked_batches(self, rows: list[BatchRow]) -> list[tuple[int, BatchRow]] | None:
        """The group statement's batch rows, checked as `_new_batches` checks them but
        without a query: the first batch of an operation whose last recorded event is not
        known here is checked by the statement (FIRST_BATCH). None when a check fails, or
        for an operation recorded anew after a pruning: the long way says why, or knows."""
        known = self._last_sequence
        pending: dict[str, int] = {}
        checked: list[tuple[int, BatchRow]] = []
        for row in rows:
            ident, first, last = row[0], row[1], row[2]
            if ident in self._restartable:
                return None
            if ident in pending or ident in known:
                if first != pending.get(ident, known.get(ident, 0)) + 1:
                    return None
                checked.append((sqlite_group.BATCH, row))
            else:
                checked.append((sqlite_group.FIRST_BATCH, row))
            pending[ident] = last
        return checked

    def _insert_batches(self, db: Database, rows: list[BatchRow]) -> None:
        """Insert batch rows in the caller's transaction, refusing overlaps and gaps."""
        _insert_rows(db.conn, _INSERT_BATCH, self._new_batches(db, rows))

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
            if self._lock_file is not None:
                self._lock_file.close()


class _RowWrite(RowWrite):
    """One operation row written inside a transaction, and the store's caches after it.

    The executive passes the same tree object until a run ends, then one with the node
    states: a tree is serialized and written only when it is a new one, and that final
    one only once the run's last events are committed (maintenance.py writes it).
    """

    def __init__(
        self,
        store: SqliteStore,
        record: OperationRecord,
        earlier: Mapping[str, behavior_tree_pb2.BehaviorTree] | None = None,
    ) -> None:
        super().__init__(store, record, earlier)
        self.late_trees = store._late_trees
        ident = record.operation_id
        known = ident in store._trees or bool(earlier and ident in earlier)
        self.late = not self.unchanged and record.state in TERMINAL and known
        self.data = b"" if self.unchanged or self.late else record.tree.SerializeToString()
        self.size = len(self.data)
        self.updated = False

    @property
    def updates(self) -> bool:
        """Whether the row is an UPDATE without its tree (the record has that tree, or
        gets the final one late); else the whole row is written."""
        return self.unchanged or self.late

    def row(self, whole: bool) -> dict[str, Any]:
        """Its columns, id first; the tree too for the `whole` row."""
        row: dict[str, Any] = {"id": self.record.operation_id, **operation_values(self.record)}
        if whole:
            row["tree"] = self.data or self.record.tree.SerializeToString()
        return row

    def committed(self) -> None:
        super().committed()
        if self.late and self.updated:
            self.late_trees[self.record.operation_id] = self.record.tree

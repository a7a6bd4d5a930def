"""The durable record: operations, events and blackboards in one SQLite file (DESIGN §8).

Written through sqlite-utils, WAL mode, synchronous=NORMAL: a committed
transaction is in the WAL file when `append_events` returns, so it survives
the process being killed (SIGKILL included); only a power loss can take the
last commits back. The executive publishes an event only after its batch is
committed, so a watcher is never shown an event the record then lacks.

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
written by a background thread (_Background).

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
import fcntl
import io
import json
import logging
import os
import pickle
import sqlite3
import threading
import time
from collections.abc import Callable, Collection, Iterable, Iterator, Mapping, Sequence
from dataclasses import fields
from itertools import chain
from typing import IO, Any, Concatenate, ParamSpec, TypeVar

from btexec.server.events import EventRecord
from btexec.server.store import schema
from btexec.server.store.base import OperationRecord
from btexec.v1 import behavior_tree_pb2, executive_pb2
from google.protobuf import any_pb2
from google.protobuf.message import DecodeError
from sqlite_utils import Database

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
)
"""The stored layout of an event: a batch is the flat tuple of its events' fields in this order."""

WIDTH = len(FIELDS)
_SAME_LAYOUT = EventRecord._fields == FIELDS

ACTIVE = (
    executive_pb2.OPERATION_STATE_RUNNING,
    executive_pb2.OPERATION_STATE_SUSPENDED,
    executive_pb2.OPERATION_STATE_CANCELING,
)
TERMINAL = (
    executive_pb2.OPERATION_STATE_SUCCEEDED,
    executive_pb2.OPERATION_STATE_FAILED,
    executive_pb2.OPERATION_STATE_CANCELED,
)
RESTARTED = behavior_tree_pb2.FAILURE_REASON_EXECUTIVE_RESTARTED
RESTARTED_MESSAGE = "executive restarted"
SQLITE_HEADER = b"SQLite format 3\x00"
PICKLE_PROTOCOL = 5
LATE_TREE_DELAY = 0.05
"""Seconds after the run's last events are committed before its final tree is written."""
CHECKPOINT_BYTES = 4 << 20
"""Roughly how much is written to the WAL between two checkpoints (SQLite's own default)."""
COMMIT_OVERHEAD = 3 * 4096
"""What a commit adds to the WAL beyond its rows (index, table and header pages)."""

log = logging.getLogger(__name__)
P = ParamSpec("P")
R = TypeVar("R")


class StoreError(Exception):
    """The record cannot be opened or written; the message names the file and what to do."""


def _serialized(
    method: Callable[Concatenate[SqliteStore, P], R],
) -> Callable[Concatenate[SqliteStore, P], R]:
    """Hold the write lock for the whole method: its writes and the caches it updates."""

    def locked(self: SqliteStore, /, *args: P.args, **kwargs: P.kwargs) -> R:
        with self._write_lock:
            return method(self, *args, **kwargs)

    locked.__name__, locked.__doc__ = method.__name__, method.__doc__
    return locked


def _flatten(events: Iterable[EventRecord]) -> list[Any]:
    """Every field of every event, in FIELDS order (chain and list run in C)."""
    if _SAME_LAYOUT:
        return list(chain.from_iterable(events))
    return list(chain.from_iterable(tuple(getattr(e, name) for name in FIELDS) for e in events))


def encode_events(events: Iterable[EventRecord]) -> bytes:
    """A batch as stored in event_batches.data: the flat list, pickled (protocol 5).

    Pickle because it runs in C, memoizes the repeated strings (the operation name,
    node names) and its protocols stay readable across Python versions; only
    ints and strings in a list are stored, and `_Plain` reads nothing else.
    """
    return pickle.dumps(_flatten(events), PICKLE_PROTOCOL)


class _Plain(pickle.Unpickler):
    """Unpickles lists, ints and strings only: a damaged or crafted row cannot run code."""

    def find_class(self, module: str, name: str) -> Any:
        raise pickle.UnpicklingError(f"a stored event batch names {module}.{name}")


def decode_events(operation: str, data: bytes, count: int) -> list[EventRecord]:
    """The events of one batch row, checked for shape (the file may be damaged)."""
    try:
        flat = _Plain(io.BytesIO(data)).load()
    except Exception as error:  # whatever a damaged pickle raises
        raise StoreError(f"events of {operation} are unreadable: {error!r}") from None
    if (
        not isinstance(flat, list)
        or len(flat) != count * WIDTH
        or flat[0::WIDTH].count(operation) != count
    ):
        raise StoreError(f"events of {operation} are damaged (a batch of {count} does not parse)")
    rows = zip(*[iter(flat)] * WIDTH, strict=True)
    if _SAME_LAYOUT:
        return list(map(EventRecord._make, rows))
    return [EventRecord(**dict(zip(FIELDS, row, strict=True))) for row in rows]


class SqliteStore:
    """The Store protocol on an SQLite file; raises StoreError with a clear message."""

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
        self._closed = False
        self._lock_file = _lock(self.path)
        try:
            self.db = self._open()
        except BaseException:
            self._lock_file.close()
            raise
        self._background = _Background(self)

    # -- opening ---------------------------------------------------------------

    def _open(self) -> Database:
        path = self.path
        if os.path.isdir(path):
            raise StoreError(f"{path} is a directory; --db needs a file path")
        _check_header(path)
        try:
            conn = sqlite3.connect(path, timeout=10.0, check_same_thread=False)
        except sqlite3.Error as error:
            raise StoreError(f"cannot open the record {path}: {error}") from None
        db = Database(conn, execute_plugins=False)
        try:
            self._prepare(db)
        except sqlite3.Error as error:
            conn.close()
            raise StoreError(_explain(path, error)) from None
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
            _quick_check(db, path)  # before anything is written into it
            db.enable_wal()
            _migrate(db, version, path)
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
        db.execute("PRAGMA wal_autocheckpoint = 0")  # _Background does it off the commit path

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
            self._background.wrote(size + COMMIT_OVERHEAD)

    # -- writes (the writer thread) -----------------------------------------------

    @_serialized
    def save_operation(self, record: OperationRecord) -> None:
        ident = record.operation_id
        failure = record.failure
        row: dict[str, Any] = {
            "id": ident,
            "tree_name": record.tree.name,
            "state": record.state,
            "create_time": record.create_time,
            "start_time": record.start_time,
            "end_time": record.end_time,
            "execution": record.execution,
            "last_sequence": record.last_sequence,
            "failure_reason": failure.failure_reason if failure is not None else None,
            "failure_message": failure.failure_message if failure is not None else None,
            "failure": failure.SerializeToString() if failure is not None else None,
            "blackboard_keys": json.dumps(record.blackboard_keys),
        }
        self._write_late_trees(ident)
        # The executive passes the same tree object until a run ends, then one with the
        # node states: a tree is serialized and written only when it is a new one, and
        # that final one only after the next event batch (the run's last events, which
        # watchers are waiting for) is committed.
        tree = record.tree
        unchanged = self._trees.get(ident) is tree
        late = not unchanged and record.state in TERMINAL and ident in self._trees
        data = b"" if unchanged or late else tree.SerializeToString()
        with self._writing(f"operation {ident}", len(data)) as db:
            updated = False
            if unchanged or late:  # sqlite-utils' update() would read the whole row, tree and all
                columns = [column for column in row if column != "id"]
                cursor = db.execute(
                    f"UPDATE operations SET {', '.join(f'{c} = ?' for c in columns)} WHERE id = ?",
                    [*(row[c] for c in columns), ident],
                )
                updated = cursor.rowcount == 1
            if not updated:
                row["tree"] = data or tree.SerializeToString()
                db.table("operations").insert(row, replace=True)
        if record.state in TERMINAL:
            self._trees.pop(ident, None)
        else:
            self._trees[ident] = tree
        if late and updated:
            self._late_trees[ident] = tree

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
        rows: list[tuple[str, int, int, int, int, bytes]] = []
        for name, flat in _batches(events):
            ident = name.removeprefix("operations/")
            count = len(flat) // WIDTH
            first, last = flat[1], flat[-WIDTH + 1]
            if last - first + 1 != count:  # the EventLog numbers them one by one
                raise StoreError(f"events {first}..{last} of {name} are not contiguous")
            data = pickle.dumps(flat, PICKLE_PROTOCOL)
            rows.append((ident, first, last, count, schema.EVENTS_FORMAT, data))
        size = sum(len(row[5]) for row in rows)
        self._write_late_trees()
        self._commit_batches(rows, size, events[0].operation)
        if self._late_trees:
            self._late_ready.update(row[0] for row in rows if row[0] in self._late_trees)
            self._background.soon()

    def _commit_batches(
        self, rows: list[tuple[str, int, int, int, int, bytes]], size: int, name: str
    ) -> None:
        with self._writing(f"events of {name}", size) as db:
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
        self._last_sequence.update((row[0], row[2]) for row in rows)
        self._restartable.difference_update(row[0] for row in rows)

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

    @_serialized
    def recover_interrupted(self) -> list[str]:
        """Fail what was running when the executive died; returns their ids.

        Each gets one operation event (FAILED, FAILURE_REASON_EXECUTIVE_RESTARTED)
        right after its last committed one, so its sequence stays contiguous and a
        watcher resuming after the restart gets the rest and then the end. One
        whose terminal event was committed but not its final row takes the state
        that event says instead.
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
            with self._writing(f"the recovery of operation {ident}") as db:
                self._last_sequence.pop(ident, None)
                last = self._last_event(db, ident)
                if last is not None and last.operation_state in TERMINAL:
                    event = last
                else:
                    event = EventRecord(
                        f"operations/{ident}",
                        self._known_sequence(db, ident) + 1,
                        execution,
                        "",
                        0,
                        "",
                        0,
                        0,
                        RESTARTED,
                        RESTARTED_MESSAGE,
                        time.time_ns(),
                        executive_pb2.OPERATION_STATE_FAILED,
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
                failure = None
                if event.operation_state == executive_pb2.OPERATION_STATE_FAILED:
                    failure = executive_pb2.NodeFailure(
                        failure_reason=event.failure_reason,  # type: ignore[arg-type]
                        failure_message=event.failure_message,
                    )
                db.table("operations").update(
                    ident,
                    {
                        "state": event.operation_state,
                        "end_time": event.time_ns / 1e9,
                        "last_sequence": event.sequence,
                        "failure_reason": failure.failure_reason if failure else None,
                        "failure_message": failure.failure_message if failure else None,
                        "failure": failure.SerializeToString() if failure else None,
                    },
                )
            self._last_sequence[ident] = event.sequence
        return [ident for ident, _ in interrupted]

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
        return _record(self.path, rows[0]) if rows else None

    def list_operations(
        self, states: Iterable[int] = (), limit: int = 100, after_id: str = ""
    ) -> list[OperationRecord]:
        wanted = sorted(set(states))
        conditions = []
        parameters: list[Any] = []
        if wanted:
            conditions.append(f"state IN ({', '.join('?' * len(wanted))})")
            parameters += wanted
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
        return [_record(self.path, row) for row in rows]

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


class _Background:
    """The store's second thread: WAL checkpoints and final trees, off the writer's path.

    SQLite would otherwise checkpoint inside whichever commit crosses 1000 pages,
    fsyncs included (tens of ms here), and the events of that commit would wait for
    it; a PASSIVE checkpoint on its own connection runs beside the writer without
    blocking it. A run's final tree (400 KB for 10,000 nodes) is written
    LATE_TREE_DELAY after its last events are committed, so the watchers waiting
    for those events do not wait for the tree too (the writer also writes it first
    thing at its next write, and at close).
    """

    def __init__(self, store: SqliteStore) -> None:
        self._store = store
        self._pending = 0
        self._checkpoint_due = False
        self._trees_due = False
        self._wake = threading.Event()
        self._stopping = False
        self._thread = threading.Thread(target=self._work, name="store-background", daemon=True)
        self._thread.start()

    def wrote(self, size: int) -> None:
        """Called by the writer after each commit."""
        self._pending += size
        if self._pending >= CHECKPOINT_BYTES:
            self._pending = 0
            self._checkpoint_due = True
            self._wake.set()

    def soon(self) -> None:
        """Final trees are ready to be written."""
        self._trees_due = True
        self._wake.set()

    def _work(self) -> None:
        conn = sqlite3.connect(self._store.path, timeout=10.0, check_same_thread=False)
        try:
            while True:
                self._wake.wait()
                self._wake.clear()
                if self._stopping:
                    return
                if self._trees_due:
                    self._trees_due = False
                    time.sleep(LATE_TREE_DELAY)
                    if self._stopping:
                        return
                    with contextlib.suppress(StoreError):  # closed meanwhile
                        self._store._write_late_trees()
                if self._checkpoint_due:
                    self._checkpoint_due = False
                    try:
                        conn.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchall()
                    except sqlite3.Error as error:  # the next one will try again
                        log.warning("checkpoint of %s failed: %s", self._store.path, error)
        finally:
            conn.close()

    def close(self) -> None:
        self._stopping = True
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join()


def _batches(events: Sequence[EventRecord]) -> Iterator[tuple[str, list[Any]]]:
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


def _delete(db: Database, idents: Sequence[str]) -> None:
    marks = ", ".join("?" * len(idents))
    for table in ("event_batches", "blackboards"):
        db.table(table).delete_where(f"operation_id IN ({marks})", idents)
    db.table("operations").delete_where(f"id IN ({marks})", idents)


class StoredRecord(OperationRecord):
    """A record read from the file; its tree is parsed when first used.

    ListOperations reads every stored record to merge and sort them, and shows
    one page: parsing only what is shown saves about 1 ms per 10,000-node tree.
    """

    def __init__(self, path: str, tree: bytes, **fields: Any) -> None:
        self._path = path
        self._tree_bytes: bytes | None = tree
        self._tree: behavior_tree_pb2.BehaviorTree | None = None
        super().__init__(tree=None, **fields)  # type: ignore[arg-type]

    @property  # type: ignore[override]
    def tree(self) -> behavior_tree_pb2.BehaviorTree:
        if self._tree is None:
            data, self._tree_bytes = self._tree_bytes or b"", None
            try:
                self._tree = behavior_tree_pb2.BehaviorTree.FromString(data)
            except DecodeError as error:
                raise StoreError(
                    f"the tree of operation {self.operation_id} in {self._path} is damaged: {error}"
                ) from None
        return self._tree

    @tree.setter
    def tree(self, value: behavior_tree_pb2.BehaviorTree | None) -> None:
        if value is not None:
            self._tree, self._tree_bytes = value, None

    def __eq__(self, other: object) -> bool:
        """Equal to any OperationRecord with the same fields (not only to StoredRecords)."""
        if not isinstance(other, OperationRecord):
            return NotImplemented
        return all(getattr(self, f.name) == getattr(other, f.name) for f in fields(OperationRecord))

    __hash__ = None  # type: ignore[assignment]


def _record(path: str, row: Mapping[str, Any]) -> OperationRecord:
    ident = row["id"]
    try:
        failure = (
            executive_pb2.NodeFailure.FromString(row["failure"])
            if row["failure"] is not None
            else None
        )
        keys = json.loads(row["blackboard_keys"]) if row["blackboard_keys"] else []
    except (DecodeError, ValueError) as error:
        raise StoreError(f"operation {ident} in {path} is damaged: {error}") from None
    return StoredRecord(
        path,
        row["tree"],
        operation_id=ident,
        state=row["state"],
        create_time=row["create_time"],
        start_time=row["start_time"],
        end_time=row["end_time"],
        execution=row["execution"],
        last_sequence=row["last_sequence"],
        failure=failure,
        blackboard_keys=list(keys),
    )


def _lock(path: str) -> IO[str]:
    """Hold PATH.lock for the life of the store, or say who holds it."""
    lock_path = f"{path}.lock"
    folder = os.path.dirname(os.path.abspath(path))
    try:
        os.makedirs(folder, exist_ok=True)
        handle = open(lock_path, "a+")  # noqa: SIM115 - held open until close()
    except OSError as error:
        raise StoreError(
            f"cannot use {path} for the record: {error.strerror} ({error.filename}); "
            "pass a --db in a writable folder"
        ) from None
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "unknown"
        handle.close()
        raise StoreError(
            f"{path} is in use by another executive (pid {holder}, lock {lock_path}); "
            "stop it or pass another --db"
        ) from None
    except OSError as error:
        handle.close()
        raise StoreError(f"cannot lock {lock_path}: {error.strerror}") from None
    handle.seek(0)
    handle.truncate()
    handle.write(f"{os.getpid()}\n")
    handle.flush()
    return handle


def _check_header(path: str) -> None:
    """Refuse a file that is not SQLite before SQLite gets a chance to misreport it."""
    try:
        with open(path, "rb") as handle:
            header = handle.read(len(SQLITE_HEADER))
    except FileNotFoundError:
        return
    except OSError as error:
        raise StoreError(f"cannot read {path}: {error.strerror}") from None
    if header and header != SQLITE_HEADER:
        raise StoreError(
            f"{path} is not a btexec record (not an SQLite database: it starts with "
            f"{header[:8]!r}); move it away or pass another --db"
        )


def _quick_check(db: Database, path: str) -> None:
    """SQLite's structural check (43 ms for a 155 MB record here): a damaged file is refused."""
    problems = [str(row[0]) for row in db.execute("PRAGMA quick_check(5)").fetchall()]
    if problems != ["ok"]:
        found = "; ".join(" ".join(problem.split()) for problem in problems)
        raise StoreError(
            f"{path} is damaged ({found}); restore it from a backup or pass another --db"
        )


def _migrate(db: Database, version: int, path: str) -> None:
    while version < schema.VERSION:
        step = schema.MIGRATIONS.get(version)
        if step is None:
            raise StoreError(
                f"{path} is at record schema {version} and this btexec has no migration "
                f"from it; pass another --db"
            )
        with db.atomic():
            step(db)
            version += 1
            db.execute(f"PRAGMA user_version = {version}")


def _explain(path: str, error: sqlite3.Error) -> str:
    name = getattr(error, "sqlite_errorname", "")
    if name in ("SQLITE_NOTADB", "SQLITE_CORRUPT"):
        return f"{path} is damaged or not a btexec record ({error}); pass another --db"
    if name.startswith("SQLITE_READONLY") or name.startswith("SQLITE_CANTOPEN"):
        return f"{path} cannot be written ({error}); pass a --db on a writable disk"
    if name == "SQLITE_FULL":
        return f"{path}: the disk is full ({error}); free some space or pass another --db"
    return f"cannot open the record {path}: {error}"

"""The record of a fleet: many executives, one per cell, on one PostgreSQL database.

`btexec serve --db postgresql://USER@HOST:PORT/DB --cell NAME` keeps the same record as the
SQLite store (operations, event batches, blackboards, audit; the same encodings, so
`event_batches.decode_events` reads both) in the schema ``btexec`` of that database
(postgres_schema.py), every row tagged with its cell. An executive sees and writes only its
own cell's rows; `fleet_query.py` reads across cells without any executive.

Why psycopg 3 (sync) rather than asyncpg: the Store protocol is synchronous by design; every
write comes from the store writer's own thread (writer.py) and reads come through
asyncio.to_thread, never from the event loop. psycopg's blocking connections fit that as
it is; asyncpg would need an event loop of its own in the writer thread (or its calls
bridged back and forth to the executive's loop) for no gain. psycopg 3 is also the project
that libpq's own maintainers keep, and its binary wheel brings libpq with it.

The same rules as the SQLite record:

- Committed before visible: a write returns once its transaction has committed, and the
  executive shows nothing before that (DESIGN §10). A state change's row goes in the same
  transaction as the batch holding its state event (`commit`). The writes the executive
  makes all the time (a batch; a batch with its row; a created row) are each one statement
  in autocommit, so one round trip: each round trip is a GIL hand-off between the writer
  thread and the busy interpreter, and BEGIN/COMMIT around them cost the control-flow bench
  ~0.1-0.4x of the in-memory store's time (bench/fleet.py).
- Acknowledged means durable: every connection runs with synchronous_commit = on (whatever
  the server's default), so COMMIT returns once the commit is flushed to the server's WAL.
- One executive per cell: an advisory lock (postgres_cells.py); a second executive for the
  same cell is refused with who holds it.
- Restart: `recover_interrupted` ends only this cell's operations that were running, as
  SQLite does for its file; another cell's running operations are never touched.
- Versioned schema, migrated at start, a newer one refused (postgres_schema.py).
- Retention: `prune` deletes only this cell's finished operations.
- A lost connection is ridden out within a bound (postgres_link.py).

Operation ids are the table's key across cells (they are uuid4s), so `operations/{id}`
names one operation in the whole fleet; a row of another cell with the same id is refused.

A run's final tree goes in with its final row, in the same statement: PostgreSQL needs no
background thread (no WAL checkpoints to run, autovacuum reclaims pruned rows).
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from collections.abc import Collection, Iterable, Iterator, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import psycopg
from btexec.server.events import EventRecord
from btexec.server.replay import replay
from btexec.server.store import base, postgres_cells, postgres_schema, schema
from btexec.server.store.base import AuditRecord, OperationRecord
from btexec.server.store.errors import StoreError
from btexec.server.store.event_batches import decode_events, encode_events
from btexec.server.store.postgres_link import OUTAGE_LIMIT, Conn, Link, connect
from btexec.server.store.sqlite import (
    ACTIVE,
    AUDIT_KEEP,
    AUDIT_TRIM_EVERY,
    NO_FAILURE_REASON,
    RESTARTED,
    RESTARTED_MESSAGE,
    TERMINAL,
    UNSPECIFIED_NODE_STATE,
    _batch_rows,
    _BatchRow,
    _failure_columns,
)
from btexec.server.store.stored_record import record_from_row
from btexec.v1 import behavior_tree_pb2, executive_pb2
from google.protobuf import any_pb2
from google.protobuf.message import DecodeError
from psycopg import conninfo
from psycopg.rows import dict_row

if TYPE_CHECKING:
    from btexec.server.store.base import TreeRecord

log = logging.getLogger(__name__)

MAX_READERS = 2
"""Reader connections per store (per cell): besides its writer."""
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
OPERATION_COLUMNS = "id, tree, " + ", ".join(COLUMNS)
PLACES = ["%b" if column == "failure" else "%s" for column in COLUMNS]
"""Placeholders of COLUMNS: bytes go in binary (%b), not hex-encoded text (twice the size,
encoded here and decoded by the server)."""
SETTERS = ", ".join(f"{column} = {place}" for column, place in zip(COLUMNS, PLACES, strict=True))


def is_postgres_url(db: str) -> bool:
    return db.startswith(("postgresql://", "postgres://"))


def describe(url: str) -> str:
    """The URL as it may be shown: host, port and database, never a password."""
    try:
        parts = conninfo.conninfo_to_dict(url)
    except psycopg.ProgrammingError:
        return "the PostgreSQL record (a --db that does not parse)"
    host = parts.get("host") or "localhost"
    port = parts.get("port") or "5432"
    return f"postgresql://{host}:{port}/{parts.get('dbname') or ''}"


class PostgresStore:
    """The Store protocol on a PostgreSQL database, for one cell; raises StoreError."""

    group_commit = False  # one transaction per batch, as before the Store protocol said so

    def __init__(self, url: str, cell: str, outage_limit: float = OUTAGE_LIMIT) -> None:
        self.url = url
        self.where = where = describe(url)
        try:
            self.cell = postgres_cells.check_name(cell)
        except ValueError as error:
            raise StoreError(str(error)) from None
        if outage_limit <= 0:
            raise StoreError(f"--db-outage-limit {outage_limit:g}: give a number of seconds > 0")
        try:
            conninfo.conninfo_to_dict(url)
        except psycopg.ProgrammingError as error:
            raise StoreError(f"--db {where}: {error}") from None
        self.path = where  # what record_from_row names in its errors
        self._write_lock = threading.RLock()
        self._idle: list[Conn] = []  # reader connections not in use
        self._reader_count = 0  # reader connections open, in use or idle
        self._readers_free = threading.Condition()
        self._restartable: set[str] = set()
        self._trees: dict[str, behavior_tree_pb2.BehaviorTree] = {}
        self._last_sequence: dict[str, int] = {}
        self._audit_appended = 0
        self._unrecorded: set[str] = set()  # their writes failed past the outage bound
        self._settling = False
        self._closed = False
        self._lock_key = 0
        self.migrated_from = 0
        try:
            self._link = Link(url, where, outage_limit, self._open, self._reopen)
        except psycopg.OperationalError as error:
            reason = " ".join(str(error).split())
            raise StoreError(f"cannot reach the record {where}: {reason}; check --db") from None
        except psycopg.Error as error:
            raise StoreError(f"cannot open the record {where}: {error}") from None

    # -- opening -----------------------------------------------------------------

    def _open(self, conn: Conn) -> None:
        """Layout checked or migrated, the cell registered and locked (first connection)."""
        try:
            with conn.transaction():
                self.migrated_from = postgres_schema.prepare(conn, self.where)
                self._lock_key = postgres_cells.register(conn, self.cell)
        except postgres_schema.SchemaProblem as error:
            raise StoreError(str(error)) from None
        try:
            postgres_cells.lock(conn, self.cell, self._lock_key, self.where)
        except postgres_cells.CellInUse as error:
            raise StoreError(str(error)) from None

    def _reopen(self, conn: Conn) -> None:
        """A new writer connection after a lost one: the cell's lock again, caches dropped
        (a commit under way when the connection went may or may not have happened)."""
        try:
            postgres_cells.relock(conn, self.cell, self._lock_key, self.where)
        except postgres_cells.CellInUse as error:
            raise StoreError(str(error)) from None
        self._last_sequence.clear()
        self._trees.clear()

    def announce(self, address: str) -> None:
        """Where this cell's executive listens, for the fleet view."""
        self._write("the address of the executive", lambda c: postgres_cells.announce(
            c, self.cell, address))  # fmt: skip

    def _write(self, what: str, work: Any, operation: str = "", transaction: bool = True) -> Any:
        """`work` in one transaction on the writer connection. A write of `operation` that
        failed because the record stayed unreachable past the bound is remembered, and once
        the record is back that operation is ended in it (`_settle_unrecorded`)."""
        with self._write_lock:
            if self._closed:
                raise StoreError(f"the record {self.where} is closed")
            try:
                result = self._link.run(what, work, transaction)
            except StoreError:
                if operation and self._link.down_since is not None:
                    self._unrecorded.add(operation)
                raise
            if self._unrecorded and not self._settling:
                self._settle_unrecorded()
            return result

    def _settle_unrecorded(self) -> None:
        """The record is back after an outage past the bound: the operations whose events
        it lost (the executive failed them, and could not record even that) are ended in
        it as FAILED, with why, as a restart would; an operation whose end the executive
        did record meanwhile is left as it is."""
        self._settling = True
        try:
            doomed, self._unrecorded = sorted(self._unrecorded), set()
            rows = self._link.run(
                "the end of operations whose events were lost",
                lambda conn: conn.execute(
                    "SELECT id, execution FROM btexec.operations WHERE cell = %s AND "
                    "id = ANY(%s) AND state = ANY(%s)",
                    [self.cell, doomed, list(ACTIVE)],
                ).fetchall(),
            )
            lost = executive_pb2.NodeFailure(
                failure_reason=behavior_tree_pb2.FAILURE_REASON_UNSPECIFIED,
                failure_message=(
                    f"the executive could not record the operation: the record {self.where} "
                    f"was unreachable for more than --db-outage-limit "
                    f"{self._link.outage_limit:g} s"
                ),
            )
            for ident, execution in rows:
                log.warning("operation %s: ended in the record after its events were lost", ident)
                self._end(str(ident), int(execution), executive_pb2.OPERATION_STATE_FAILED, lost)
        except StoreError as error:  # tried again after the next write
            log.warning("%s", error)
        finally:
            self._settling = False

    # -- writes (the writer thread) ------------------------------------------------

    def save_operation(self, record: OperationRecord) -> None:
        with self._write_lock:
            row = _RowWrite(self, record)
            self._write(
                f"operation {record.operation_id}",
                lambda conn: row.write(conn, []),
                record.operation_id,
                transaction=False,
            )
            row.committed()

    def append_events(self, events: Sequence[EventRecord]) -> None:
        if not events:
            return
        rows, _ = _batch_rows(events)
        with self._write_lock:
            ident = events[0].operation.removeprefix("operations/")
            self._write(  # one INSERT statement: atomic without BEGIN and COMMIT
                f"events of {events[0].operation}",
                lambda conn: self._execute(conn, _batch_insert(self._new_batches(conn, rows))),
                ident,
                transaction=False,
            )
            self._inserted(rows)

    def commit(self, events: Sequence[EventRecord], row: OperationRecord) -> None:
        """The batch holding a state event and the row saying that state, all or nothing:
        one statement (the batch's INSERT in a WITH clause of the row's), so one round trip."""
        rows, _ = _batch_rows(events) if events else ([], 0)
        with self._write_lock:
            write = _RowWrite(self, row)
            self._write(
                f"events of operations/{row.operation_id}",
                lambda conn: write.write(conn, self._new_batches(conn, rows)),
                row.operation_id,
                transaction=False,
            )
            write.committed()
            self._inserted(rows)

    def _new_batches(self, conn: Conn, rows: list[_BatchRow]) -> list[tuple[Any, ...]]:
        """The batch rows to insert (with their cell), refusing overlaps and gaps; a batch
        the record holds already after a lost connection is left out (it was committed)."""
        pending: dict[str, int] = {}
        written: set[tuple[str, int]] = set()  # committed just before a connection went
        for ident, first, last, *_ in rows:
            known = pending[ident] if ident in pending else self._known_sequence(conn, ident)
            if first <= known:
                if self._link.retrying and self._holds_batch(conn, ident, first, last):
                    written.add((ident, first))
                    pending[ident] = max(known, last)
                    continue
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
        return [(*row, self.cell) for row in rows if (row[0], row[1]) not in written]

    @staticmethod
    def _execute(conn: Conn, statement: tuple[str, list[Any]]) -> None:
        if statement[0]:
            conn.execute(statement[0].encode(), statement[1])

    def _holds_batch(self, conn: Conn, ident: str, first: int, last: int) -> bool:
        row = conn.execute(
            "SELECT 1 FROM btexec.event_batches WHERE operation_id = %s AND first_sequence = %s "
            "AND last_sequence = %s",
            [ident, first, last],
        ).fetchone()
        return row is not None

    def _inserted(self, rows: list[_BatchRow]) -> None:
        for row in rows:
            self._last_sequence[row[0]] = max(self._last_sequence.get(row[0], 0), row[2])
        self._restartable.difference_update(row[0] for row in rows)

    def _known_sequence(self, conn: Conn, ident: str) -> int:
        known = self._last_sequence.get(ident)
        if known is None:
            row = conn.execute(
                "SELECT max(last_sequence) FROM btexec.event_batches WHERE operation_id = %s",
                [ident],
            ).fetchone()
            known = self._last_sequence[ident] = int(row[0] or 0) if row else 0
        return known

    def save_blackboard(
        self, operation_id: str, execution: int, values: Mapping[str, any_pb2.Any]
    ) -> None:
        rows = [
            (operation_id, key, execution, value.type_url, value.value, self.cell)
            for key, value in values.items()
        ]

        def work(conn: Conn) -> None:
            conn.execute(
                "DELETE FROM btexec.blackboards WHERE operation_id = %s AND cell = %s",
                [operation_id, self.cell],
            )
            if rows:
                with conn.cursor() as cursor:
                    cursor.executemany(
                        "INSERT INTO btexec.blackboards (operation_id, key, execution, "
                        "type_url, value, cell) VALUES (%s, %s, %s, %s, %b, %s)",
                        rows,
                    )

        self._write(f"the blackboard of operation {operation_id}", work)

    def delete_operation(self, operation_id: str) -> None:
        with self._write_lock:
            self._write(
                f"the deletion of operation {operation_id}",
                lambda conn: self._delete(conn, [operation_id]),
            )
            self._forget([operation_id])

    def _delete(self, conn: Conn, idents: Sequence[str]) -> None:
        for table in ("event_batches", "blackboards"):
            conn.execute(
                f"DELETE FROM btexec.{table} WHERE operation_id = ANY(%s) AND cell = %s",
                [list(idents), self.cell],
            )
        conn.execute(
            "DELETE FROM btexec.operations WHERE id = ANY(%s) AND cell = %s",
            [list(idents), self.cell],
        )

    def _forget(self, idents: Iterable[str]) -> None:
        for ident in idents:
            self._restartable.add(ident)
            self._trees.pop(ident, None)
            self._last_sequence.pop(ident, None)

    # -- restart -------------------------------------------------------------------

    def recover_interrupted(self) -> list[str]:
        """Fail what this cell was running when its executive died; returns their ids.

        The same as SqliteStore.recover_interrupted, for this cell's rows only: each gets
        one FAILED (EXECUTIVE_RESTARTED) event right after its last committed one, and its
        blackboard rebuilt from its write events; finished rows are brought into line.
        """
        with self._write_lock:
            rows = self._write(
                "the recovery of interrupted operations",
                lambda conn: conn.execute(
                    "SELECT id, execution FROM btexec.operations WHERE cell = %s AND "
                    "state = ANY(%s) ORDER BY create_time, id",
                    [self.cell, list(ACTIVE)],
                ).fetchall(),
            )
            interrupted = [(str(ident), int(execution)) for ident, execution in rows]
            for ident, execution in interrupted:
                restarted = executive_pb2.NodeFailure(
                    failure_reason=RESTARTED,
                    failure_message=RESTARTED_MESSAGE,
                )
                self._end(ident, execution, executive_pb2.OPERATION_STATE_FAILED, restarted)
                events = (e for e in self.events(ident) if e.execution == execution)
                self.save_blackboard(ident, execution, replay(events).values)
            self._reconcile()
            return [ident for ident, _ in interrupted]

    def _reconcile(self) -> None:
        rows = self._write(
            "the check of finished operations",
            lambda conn: conn.execute(
                "SELECT id, execution, state, failure, last_sequence, (SELECT b.last_sequence "
                "FROM btexec.event_batches b WHERE b.operation_id = o.id ORDER BY "
                "b.first_sequence DESC LIMIT 1) FROM btexec.operations o WHERE cell = %s AND "
                "state = ANY(%s)",
                [self.cell, list(TERMINAL)],
            ).fetchall(),
        )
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
        """Row and events agree on the operation's end (SqliteStore._end), one transaction."""

        def work(conn: Conn) -> EventRecord:
            end_failure = failure
            last = self._last_event(conn, ident)
            if last is not None and last.operation_state in TERMINAL:
                event = last
                same = row_failure_wins and last.operation_state == state
                end_failure = failure if same else None
                if not same and event.operation_state == executive_pb2.OPERATION_STATE_FAILED:
                    end_failure = executive_pb2.NodeFailure(
                        failure_reason=event.failure_reason,
                        failure_message=event.failure_message,
                    )
            else:
                self._last_sequence.pop(ident, None)
                event = EventRecord(
                    f"operations/{ident}",
                    self._known_sequence(conn, ident) + 1,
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
                conn.execute(
                    "INSERT INTO btexec.event_batches (operation_id, first_sequence, "
                    "last_sequence, count, format, data, cell) VALUES (%s, %s, %s, 1, %s, %b, %s)",
                    [
                        ident,
                        event.sequence,
                        event.sequence,
                        schema.EVENTS_FORMAT,
                        encode_events([event]),
                        self.cell,
                    ],
                )
            columns = _failure_columns(end_failure)
            conn.execute(
                "UPDATE btexec.operations SET state = %s, end_time = %s, last_sequence = %s, "
                "failure_reason = %s, failure_message = %s, failure = %b WHERE id = %s",
                [
                    event.operation_state,
                    event.time_ns / 1e9,
                    event.sequence,
                    columns["failure_reason"],
                    columns["failure_message"],
                    columns["failure"],
                    ident,
                ],
            )
            return event

        with self._write_lock:
            self._last_sequence.pop(ident, None)
            event = self._write(f"the recovery of operation {ident}", work)
            self._last_sequence[ident] = event.sequence

    def _last_event(self, conn: Conn, ident: str) -> EventRecord | None:
        row = conn.execute(
            "SELECT count, format, data FROM btexec.event_batches WHERE operation_id = %s "
            "ORDER BY first_sequence DESC LIMIT 1",
            [ident],
        ).fetchone()
        if row is None or row[1] != schema.EVENTS_FORMAT:
            return None
        return decode_events(f"operations/{ident}", bytes(row[2]), int(row[0]))[-1]

    # -- retention -----------------------------------------------------------------

    def prune(
        self,
        keep_operations: int = 0,
        keep_seconds: float = 0.0,
        protect: Collection[str] = (),
        limit: int = 0,
    ) -> list[str]:
        """This cell's finished operations beyond the newest `keep_operations` or ended more
        than `keep_seconds` ago, oldest first, at most `limit` (SqliteStore.prune)."""
        if keep_operations <= 0 and keep_seconds <= 0:
            return []
        conditions = []
        parameters: list[Any] = [self.cell, list(TERMINAL)]
        if keep_operations > 0:
            conditions.append(
                "id NOT IN (SELECT id FROM btexec.operations WHERE cell = %s "
                "ORDER BY create_time DESC, id DESC LIMIT %s)"
            )
            parameters += [self.cell, keep_operations]
        if keep_seconds > 0:
            conditions.append("end_time < %s")
            parameters.append(time.time() - keep_seconds)
        parameters += [list(protect), limit if limit > 0 else None]
        query = (
            "SELECT id FROM btexec.operations WHERE cell = %s AND state = ANY(%s) AND "
            f"({' OR '.join(conditions)}) AND NOT (id = ANY(%s)) ORDER BY create_time, id LIMIT %s"
        )

        def work(conn: Conn) -> list[str]:
            doomed = [str(row[0]) for row in conn.execute(query, parameters)]
            if doomed:
                self._delete(conn, doomed)
            return doomed

        with self._write_lock:
            doomed: list[str] = self._write("the pruning of finished operations", work)
            self._forget(doomed)
            return doomed

    # -- audit ---------------------------------------------------------------------

    def append_audit(self, entries: Sequence[AuditRecord]) -> None:
        """The entries in one transaction; every AUDIT_TRIM_EVERY, this cell's beyond its
        newest AUDIT_KEEP go."""
        if not entries:
            return
        rows = [(self.cell, *entry[1:]) for entry in entries]
        with self._write_lock:
            self._audit_appended += len(entries)
            trim = self._audit_appended >= AUDIT_TRIM_EVERY

            def work(conn: Conn) -> None:
                with conn.cursor() as cursor:
                    cursor.executemany(
                        "INSERT INTO btexec.audit (cell, time, principal, role, rpc, operation, "
                        "code, message) VALUES (%s, %s, %s, %s, %s, %s, %s, %s)",
                        rows,
                    )
                if trim:
                    conn.execute(
                        "DELETE FROM btexec.audit WHERE cell = %s AND seq < (SELECT seq FROM "
                        "btexec.audit WHERE cell = %s ORDER BY seq DESC OFFSET %s LIMIT 1)",
                        [self.cell, self.cell, AUDIT_KEEP - 1],
                    )

            self._write("audit entries", work)
            if trim:
                self._audit_appended = 0

    def prune_audit(self, keep_seconds: float) -> None:
        if keep_seconds <= 0:
            return
        self._write(
            "the pruning of audit entries",
            lambda conn: conn.execute(
                "DELETE FROM btexec.audit WHERE cell = %s AND time < %s",
                [self.cell, time.time() - keep_seconds],
            ),
        )

    # -- reads (any thread) ----------------------------------------------------------

    def _read(self, what: str, query: str, parameters: Sequence[Any]) -> list[dict[str, Any]]:
        """Rows on a reader connection; a lost one is replaced once; errors name the record."""
        for attempt in (1, 2):
            with self._reading() as conn:
                try:
                    with conn.cursor(row_factory=dict_row) as cursor:
                        return list(cursor.execute(query.encode(), parameters))
                except psycopg.OperationalError as error:
                    if (conn.broken or conn.closed) and attempt == 1:
                        continue
                    reason = " ".join(str(error).split())
                    raise StoreError(f"cannot read {what} from {self.where}: {reason}") from None
                except psycopg.Error as error:
                    raise StoreError(f"cannot read {what} from {self.where}: {error}") from None
        raise AssertionError("unreachable")

    @contextlib.contextmanager
    def _reading(self) -> Iterator[Conn]:
        """One of at most MAX_READERS reader connections (autocommit: each query sees the
        last commit), waiting for one to be free. Reads come from the executive's worker
        threads (asyncio.to_thread); a bound keeps a fleet's connections countable: a cell
        holds its writer plus MAX_READERS (docs/scale.md)."""
        with self._readers_free:
            while not self._idle and self._reader_count >= MAX_READERS:
                self._readers_free.wait()
            if self._closed:
                raise StoreError(f"the record {self.where} is closed")
            conn = self._idle.pop() if self._idle else None
            if conn is None:
                self._reader_count += 1
        if conn is None:
            try:
                conn = connect(self.url)
            except psycopg.OperationalError as error:
                with self._readers_free:
                    self._reader_count -= 1
                    self._readers_free.notify()
                reason = " ".join(str(error).split())
                raise StoreError(f"cannot reach the record {self.where}: {reason}") from None
        try:
            yield conn
        finally:
            with self._readers_free:
                if conn.closed or conn.broken or self._closed:
                    conn.close()
                    self._reader_count -= 1
                else:
                    self._idle.append(conn)
                self._readers_free.notify()

    def get_operation(self, operation_id: str) -> OperationRecord | None:
        rows = self._read(
            f"operation {operation_id}",
            f"SELECT {OPERATION_COLUMNS} FROM btexec.operations WHERE id = %s AND cell = %s",
            [operation_id, self.cell],
        )
        return record_from_row(self.where, _bytes(rows[0])) if rows else None

    def list_operations(
        self,
        states: Iterable[int] = (),
        limit: int = 100,
        after_id: str = "",
        creator: str | None = None,
    ) -> list[OperationRecord]:
        conditions = ["cell = %s"]
        parameters: list[Any] = [self.cell]
        wanted = sorted(set(states))
        if wanted:
            conditions.append("state = ANY(%s)")
            parameters.append(wanted)
        if creator is not None:
            conditions.append("creator = %s")
            parameters.append(creator)
        if after_id:
            conditions.append(
                "(create_time, id) > (SELECT create_time, id FROM btexec.operations "
                "WHERE id = %s AND cell = %s)"
            )
            parameters += [after_id, self.cell]
        parameters.append(limit)
        rows = self._read(
            "the list of operations",
            f"SELECT {OPERATION_COLUMNS} FROM btexec.operations WHERE "
            f"{' AND '.join(conditions)} ORDER BY create_time, id LIMIT %s",
            parameters,
        )
        return [record_from_row(self.where, _bytes(row)) for row in rows]

    def audit_entries(
        self, principal: str = "", since: float = 0.0, limit: int = 100, after_seq: int = 0
    ) -> list[AuditRecord]:
        conditions = ["cell = %s", "seq > %s"]
        parameters: list[Any] = [self.cell, after_seq]
        if principal:
            conditions.append("principal = %s")
            parameters.append(principal)
        if since:
            conditions.append("time >= %s")
            parameters.append(since)
        parameters.append(limit)
        rows = self._read(
            "the audit entries",
            "SELECT seq, time, principal, role, rpc, operation, code, message FROM "
            f"btexec.audit WHERE {' AND '.join(conditions)} ORDER BY seq LIMIT %s",
            parameters,
        )
        return [AuditRecord(**row) for row in rows]

    def events(self, operation_id: str, after_sequence: int = 0) -> list[EventRecord]:
        rows = self._read(
            f"the events of operation {operation_id}",
            "SELECT first_sequence, count, format, data FROM btexec.event_batches WHERE "
            "operation_id = %s AND cell = %s AND last_sequence > %s ORDER BY first_sequence",
            [operation_id, self.cell, after_sequence],
        )
        name = f"operations/{operation_id}"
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

    def blackboard(self, operation_id: str) -> dict[str, any_pb2.Any]:
        rows = self._read(
            f"the blackboard of operation {operation_id}",
            "SELECT key, type_url, value FROM btexec.blackboards WHERE operation_id = %s "
            "AND cell = %s ORDER BY key",
            [operation_id, self.cell],
        )
        return {
            row["key"]: any_pb2.Any(type_url=row["type_url"], value=bytes(row["value"]))
            for row in rows
        }

    # -- registered trees (TreeRegistry), per cell ---------------------------------------

    def save_tree(self, record: TreeRecord) -> None:
        data = record.tree.SerializeToString(deterministic=True)
        self._write(
            f"registered tree {record.tree_id}",
            lambda conn: conn.execute(
                "INSERT INTO btexec.trees (cell, id, tree, register_time) VALUES (%s, %s, %b, %s) "
                "ON CONFLICT (cell, id) DO UPDATE SET tree = EXCLUDED.tree, "
                "register_time = EXCLUDED.register_time",
                [self.cell, record.tree_id, data, record.register_time],
            ),
        )

    def delete_tree(self, tree_id: str) -> None:
        self._write(
            f"the deletion of registered tree {tree_id}",
            lambda conn: conn.execute(
                "DELETE FROM btexec.trees WHERE cell = %s AND id = %s", [self.cell, tree_id]
            ),
        )

    def trees(self) -> list[TreeRecord]:
        rows = self._read(
            "the registered trees",
            "SELECT id, tree, register_time FROM btexec.trees WHERE cell = %s ORDER BY id",
            [self.cell],
        )
        records = []
        for row in rows:
            tree = behavior_tree_pb2.BehaviorTree()
            try:
                tree.ParseFromString(bytes(row["tree"]))
            except DecodeError as error:
                raise StoreError(
                    f"registered tree {row['id']} of cell {self.cell} in {self.where} cannot be "
                    f"read: {error}"
                ) from None
            records.append(base.TreeRecord(row["id"], tree, row["register_time"]))
        return records

    def close(self) -> None:
        with self._write_lock:
            if self._closed:
                return
            with self._readers_free:
                self._closed = True
                idle, self._idle = self._idle, []
                self._reader_count -= len(idle)
                self._readers_free.notify_all()
            for conn in idle:
                conn.close()  # those in use are closed when given back
            self._link.close()  # the session ends: PostgreSQL drops the cell's lock


def _batch_insert(batches: list[tuple[Any, ...]]) -> tuple[str, list[Any]]:
    """One INSERT of every batch row ('' when there is none): all or nothing on its own."""
    if not batches:
        return "", []
    values = ", ".join(["(%s, %s, %s, %s, %s, %b, %s)"] * len(batches))
    return (
        "INSERT INTO btexec.event_batches (operation_id, first_sequence, last_sequence, "
        f"count, format, data, cell) VALUES {values}",
        [value for row in batches for value in row],
    )


def _bytes(row: dict[str, Any]) -> dict[str, Any]:
    """bytea columns as bytes (psycopg may hand back memoryview-like buffers)."""
    for key in ("tree", "failure"):
        if row.get(key) is not None:
            row[key] = bytes(row[key])
    return row


class _RowWrite:
    """One operation row written in a transaction; the tree only when it is a new one (the
    executive passes the same tree object until a run ends)."""

    def __init__(self, store: PostgresStore, record: OperationRecord) -> None:
        self.store = store
        self.record = record
        self.unchanged = store._trees.get(record.operation_id) is record.tree

    def _values(self) -> list[Any]:
        record = self.record
        failure = _failure_columns(record.failure)
        return [
            record.tree.name,
            record.state,
            record.create_time,
            record.start_time,
            record.end_time,
            record.execution,
            record.last_sequence,
            failure["failure_reason"],
            failure["failure_message"],
            failure["failure"],
            json.dumps(record.blackboard_keys),
            record.creator,
        ]

    def write(self, conn: Conn, batches: list[tuple[Any, ...]]) -> None:
        """The row, with `batches` inserted by the same statement (autocommit: the
        statement is the transaction). The statement ends `SELECT 1 / count(rows written)`:
        a row that is not there to update, or that belongs to another cell, divides by zero,
        and that error undoes the whole statement, batches included."""
        try:
            conn.execute(*self._statement(batches, with_tree=not self.unchanged))
            return
        except psycopg.errors.DivisionByZero:
            if self.unchanged:  # no row to update (pruned meanwhile): write it whole
                try:
                    conn.execute(*self._statement(batches, with_tree=True))
                    return
                except psycopg.errors.DivisionByZero:
                    pass
        record = self.record
        raise StoreError(
            f"operation {record.operation_id} belongs to another cell of the record "
            f"{self.store.where}, not to cell {self.store.cell}; operation ids are unique "
            "across cells"
        )

    def _statement(
        self, batches: list[tuple[Any, ...]], with_tree: bool
    ) -> tuple[bytes, list[Any]]:
        record, cell = self.record, self.store.cell
        values = self._values()
        batch_sql, parameters = _batch_insert(batches)
        prefix = f"WITH batch AS ({batch_sql}), " if batch_sql else "WITH "
        if with_tree:
            row_sql = (
                f"INSERT INTO btexec.operations (id, cell, tree, {', '.join(COLUMNS)}) VALUES "
                f"(%s, %s, %b, {', '.join(PLACES)}) ON CONFLICT (id) DO UPDATE "
                f"SET tree = EXCLUDED.tree, {', '.join(f'{c} = EXCLUDED.{c}' for c in COLUMNS)} "
                "WHERE btexec.operations.cell = EXCLUDED.cell RETURNING 1"
            )
            parameters += [record.operation_id, cell, record.tree.SerializeToString(), *values]
        else:
            row_sql = (
                f"UPDATE btexec.operations SET {SETTERS} WHERE id = %s AND cell = %s RETURNING 1"
            )
            parameters += [*values, record.operation_id, cell]
        sql = f"{prefix}written AS ({row_sql}) SELECT 1 / (SELECT count(*) FROM written)::int"
        return sql.encode(), parameters

    def committed(self) -> None:
        store, ident = self.store, self.record.operation_id
        if self.record.state in TERMINAL:
            store._trees.pop(ident, None)
        else:
            store._trees[ident] = self.record.tree

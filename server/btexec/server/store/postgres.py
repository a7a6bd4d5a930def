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
  SQLite does for its file; another cell's running operations are never touched. That, and
  retention, audit, trees and the reads, is the SQLite record's own code (sql_store.py),
  scoped to the cell.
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
import logging
import threading
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

import psycopg
from btexec.server.events import EventRecord
from btexec.server.store import postgres_cells, postgres_schema
from btexec.server.store.base import BlackboardSave, OperationRecord
from btexec.server.store.errors import StoreError
from btexec.server.store.postgres_link import (
    OUTAGE_LIMIT,
    Conn,
    Link,
    connect,
    lost,
    one_line,
    read_error,
    read_rows,
)
from btexec.server.store.sql_dialect import POSTGRES
from btexec.server.store.sql_rows import (
    ACTIVE,
    COLUMNS,
    BatchRow,
    batch_rows,
    operation_values,
)
from btexec.server.store.sql_store import RowWrite, SqlStore
from btexec.v1 import behavior_tree_pb2, executive_pb2
from psycopg import conninfo

log = logging.getLogger(__name__)
R = TypeVar("R")

MAX_READERS = 2
"""Reader connections per store (per cell): besides its writer."""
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


class PostgresStore(SqlStore[Conn]):
    """The Store protocol on a PostgreSQL database, for one cell; raises StoreError.

    What it shares with the SQLite record is in sql_store.py, scoped to the cell; here are
    the connections (a writer that rides out outages, a pool of readers), the commit path's
    one-statement writes, and the end of operations whose writes were lost."""

    dialect = POSTGRES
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
        super().__init__(scope={"cell": self.cell})  # a cell reads and writes its own rows
        self.path = where  # what record_from_row names in its errors
        self._idle: list[Conn] = []  # reader connections not in use
        self._reader_count = 0  # reader connections open, in use or idle
        self._readers_free = threading.Condition()
        self._unrecorded: set[str] = set()  # their writes failed past the outage bound
        self._settling = False
        self._closed = False
        self._lock_key = 0
        self.migrated_from = 0
        try:
            self._link = Link(url, where, outage_limit, self._open, self._reopen)
        except psycopg.OperationalError as error:
            reason = one_line(error)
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

    # -- what the shared half (sql_store.py) asks of the database -----------------------

    def _write(
        self,
        what: str,
        work: Callable[[Conn], R],
        *,
        operation: str = "",
        transaction: bool = True,
        **_: object,  # size: nothing here depends on it
    ) -> R:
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

    def _read(self, what: str, query: str, parameters: Sequence[Any]) -> list[dict[str, Any]]:
        """Rows on a reader connection; a lost one is replaced once; errors name the record."""
        for attempt in (1, 2):
            with self._reading() as conn:
                try:
                    return read_rows(conn, query, parameters)
                except psycopg.Error as error:
                    if attempt == 1 and lost(conn, error):
                        continue
                    raise read_error(what, self.where, error) from None
        raise AssertionError("unreachable")

    def _execute_many(self, conn: Conn, query: str, rows: Sequence[Sequence[Any]]) -> None:
        with conn.cursor() as cursor:
            cursor.executemany(query, rows)

    def _trim_audit(self, conn: Conn, keep: int) -> None:
        """The cell's entries beyond its newest `keep` (the table holds every cell's)."""
        conn.execute(
            "DELETE FROM btexec.audit WHERE cell = %s AND seq < (SELECT seq FROM "
            "btexec.audit WHERE cell = %s ORDER BY seq DESC OFFSET %s LIMIT 1)",
            [self.cell, self.cell, keep - 1],
        )

    def _holds_batch(self, conn: Conn, ident: str, first: int, last: int) -> bool:
        """After a lost connection, a batch the record holds exactly was committed by the
        write being retried (postgres_link.py)."""
        if not self._link.retrying:
            return False
        row = conn.execute(
            "SELECT 1 FROM btexec.event_batches WHERE operation_id = %s AND first_sequence = %s "
            "AND last_sequence = %s",
            [ident, first, last],
        ).fetchone()
        return row is not None

    @property
    def _located(self) -> str:
        return f"of cell {self.cell} in {self.where}"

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
                operation=record.operation_id,
                transaction=False,
            )
            row.committed()

    def append_events(self, events: Sequence[EventRecord]) -> None:
        if not events:
            return
        rows, _ = batch_rows(events)
        with self._write_lock:
            ident = events[0].operation.removeprefix("operations/")
            self._write(  # one INSERT statement: atomic without BEGIN and COMMIT
                f"events of {events[0].operation}",
                lambda conn: self._execute(conn, self._batch_insert(self._new_batches(conn, rows))),
                operation=ident,
                transaction=False,
            )
            self._inserted(rows)

    def commit(self, events: Sequence[EventRecord], row: OperationRecord) -> None:
        """The batch holding a state event and the row saying that state, all or nothing:
        one statement (the batch's INSERT in a WITH clause of the row's), so one round trip."""
        rows, _ = batch_rows(events) if events else ([], 0)
        with self._write_lock:
            write = _RowWrite(self, row)
            self._write(
                f"events of operations/{row.operation_id}",
                lambda conn: write.write(conn, self._new_batches(conn, rows)),
                operation=row.operation_id,
                transaction=False,
            )
            write.committed()
            self._inserted(rows)

    def commit_group(
        self,
        commits: Sequence[tuple[Sequence[EventRecord], OperationRecord | None]],
        created: Sequence[OperationRecord] = (),
        blackboards: Sequence[BlackboardSave] = (),
    ) -> None:
        """Created rows, each batch with its row as `commit` writes it, then blackboards,
        one statement or transaction each (this store does not `group_commit`: the writer
        sends its writes one by one, and a group only ever comes from a caller that has
        several at once)."""
        for record in created:
            self.save_operation(record)
        for events, row in commits:
            if row is None:
                self.append_events(events)
            else:
                self.commit(events, row)
        for save in blackboards:
            self.save_blackboard(*save)

    def _batch_insert(self, batches: list[BatchRow]) -> tuple[str, list[Any]]:
        """One INSERT of every batch row, with its cell ('' when there is none): all or
        nothing on its own."""
        if not batches:
            return "", []
        values = ", ".join(["(%s, %s, %s, %s, %s, %b, %s)"] * len(batches))
        return (
            "INSERT INTO btexec.event_batches (operation_id, first_sequence, last_sequence, "
            f"count, format, data, cell) VALUES {values}",
            [value for row in batches for value in (*row, self.cell)],
        )

    @staticmethod
    def _execute(conn: Conn, statement: tuple[str, list[Any]]) -> None:
        if statement[0]:
            conn.execute(statement[0].encode(), statement[1])

    # -- reads (any thread) ----------------------------------------------------------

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
                raise StoreError(
                    f"cannot reach the record {self.where}: {one_line(error)}"
                ) from None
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


class _RowWrite(RowWrite):
    """One operation row written by one statement; the tree only when it is a new one."""

    def __init__(self, store: PostgresStore, record: OperationRecord) -> None:
        super().__init__(store, record)
        self.store = store

    def write(self, conn: Conn, batches: list[BatchRow]) -> None:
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

    def _statement(self, batches: list[BatchRow], with_tree: bool) -> tuple[bytes, list[Any]]:
        record, cell = self.record, self.store.cell
        values = list(operation_values(record).values())
        batch_sql, parameters = self.store._batch_insert(batches)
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

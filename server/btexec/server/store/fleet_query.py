"""Reading a fleet's PostgreSQL record across cells, without any executive.

`btexec ops --db postgresql://…` and the fleet view (`btexec web --fleet-db`) read here:
every cell's operations, each cell's health, one operation's events. Reads only, each on
the reader's own connection in autocommit (every query sees the last commit; nothing here
takes a lock an executive waits for). An executive's writes are committed before anything
reads them (postgres.py), so what a query shows is what the cells' executives have told
their clients, or less, never more.

A cell is live while its executive holds the cell's advisory lock (postgres_cells.py): the
lock lives exactly as long as that executive's writer session, so a killed executive is
shown as down as soon as PostgreSQL notices its connection closed.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields
from typing import Any

import psycopg
from btexec.server.events import EventRecord
from btexec.server.store import postgres_schema
from btexec.server.store.errors import StoreError
from btexec.server.store.postgres import describe, is_postgres_url
from btexec.server.store.postgres_cells import LOCK_CLASS
from btexec.server.store.postgres_link import Conn, connect, lost, one_line, read_error, read_rows
from btexec.server.store.sql_dialect import POSTGRES, Where
from btexec.server.store.sql_rows import events_from_rows, filter_operations


@dataclass(frozen=True)
class FleetOperation:
    """One operation of some cell, as its row says (no tree: a list does not need it)."""

    cell: str
    operation_id: str
    state: int  # an executive_pb2.OperationState number
    tree_name: str
    creator: str
    create_time: float  # Unix seconds
    start_time: float | None
    end_time: float | None
    execution: int
    last_sequence: int
    failure_reason: int | None
    failure_message: str | None

    @property
    def name(self) -> str:
        """The resource name its executive answers to, unique across the fleet."""
        return f"operations/{self.operation_id}"


_ROW_FIELDS = tuple(field.name for field in fields(FleetOperation) if field.name != "operation_id")
"""FleetOperation's fields that are its row's columns of the same name (its id is `id`)."""


@dataclass(frozen=True)
class CellStatus:
    """One cell: which executive opened it last and whether it is connected now."""

    name: str
    live: bool  # its executive holds the cell's lock (is connected to the record) now
    address: str  # where its executive listens ('' before its first start completed)
    host: str
    pid: int
    started: float | None  # Unix seconds of its executive's last start
    operations: dict[int, int]  # operations by state number


class FleetReader:
    """Queries across cells on one connection (reopened once if it was lost)."""

    def __init__(self, url: str) -> None:
        if not is_postgres_url(url):
            raise StoreError(
                f"--db {url!r}: a fleet's record is a PostgreSQL URL (postgresql://USER@HOST:PORT/"
                "DB); an SQLite record belongs to one executive: ask it with --address"
            )
        self.url = url
        self.where = describe(url)
        self._conn: Conn | None = None
        self._checked = False

    def _connection(self) -> Conn:
        if self._conn is None or self._conn.closed:
            try:
                self._conn = connect(self.url)
            except psycopg.OperationalError as error:
                raise StoreError(
                    f"cannot reach the record {self.where}: {one_line(error)}"
                ) from None
        return self._conn

    def _query(self, what: str, sql: str, parameters: Sequence[Any]) -> list[dict[str, Any]]:
        for attempt in (1, 2):
            conn = self._connection()
            try:
                if not self._checked:
                    self._check(conn)
                return read_rows(conn, sql, parameters)
            except psycopg.Error as error:
                if attempt == 1 and lost(conn, error):
                    self.close()
                    continue
                raise read_error(what, self.where, error) from None
        raise AssertionError("unreachable")

    def _check(self, conn: Conn) -> None:
        """A btexec record this code can read: the schema is there and not newer."""
        row = conn.execute("SELECT to_regclass('btexec.meta') IS NOT NULL").fetchone()
        if row is None or not row[0]:
            raise StoreError(
                f"{self.where} holds no btexec record (no table btexec.meta); an executive "
                "started with this --db and a --cell creates it"
            )
        meta = {str(k): str(v) for k, v in conn.execute("SELECT key, value FROM btexec.meta")}
        version = int(meta.get("schema_version", "0"))
        if meta.get("application") != postgres_schema.APPLICATION:
            raise StoreError(f"{self.where}: the schema btexec is not a btexec record")
        if version > postgres_schema.VERSION:
            raise StoreError(
                f"{self.where} was written by a newer btexec (record schema {version}; this one "
                f"knows up to {postgres_schema.VERSION}); upgrade btexec"
            )
        self._checked = True

    def operations(
        self,
        cell: str = "",
        states: Iterable[int] = (),
        creator: str | None = None,
        limit: int = 0,
        newest_first: bool = False,
    ) -> list[FleetOperation]:
        """Operations of every cell (or of `cell`), oldest first (or newest first), at most
        `limit` (0: all)."""
        where = filter_operations(Where(POSTGRES, {"cell": cell} if cell else {}), states, creator)
        order = "DESC" if newest_first else ""
        rows = self._query(
            "the operations",
            f"SELECT id, {', '.join(_ROW_FIELDS)} FROM btexec.operations{where.clause} "
            f"ORDER BY create_time {order}, id {order} LIMIT %s",
            [*where.parameters, limit if limit > 0 else None],
        )
        return [
            FleetOperation(operation_id=row["id"], **{name: row[name] for name in _ROW_FIELDS})
            for row in rows
        ]

    def cells(self) -> list[CellStatus]:
        """Every cell that ever opened the record, by name, with its operations by state."""
        rows = self._query(
            "the cells",
            "SELECT c.name, c.address, c.host, c.pid, c.started, EXISTS (SELECT 1 FROM pg_locks l "
            "WHERE l.locktype = 'advisory' AND l.classid::bigint = %s AND l.objid::bigint = "
            "c.lock_key AND l.objsubid = 2 AND l.granted) AS live FROM btexec.cells c ORDER BY "
            "c.name",
            [LOCK_CLASS],
        )
        counts: dict[str, dict[int, int]] = {}
        for row in self._query(
            "the operations by state",
            "SELECT cell, state, count(*) AS n FROM btexec.operations GROUP BY cell, state",
            [],
        ):
            counts.setdefault(row["cell"], {})[row["state"]] = row["n"]
        return [
            CellStatus(
                live=bool(row["live"]),
                operations=counts.get(row["name"], {}),
                **{name: row[name] for name in ("name", "address", "host", "pid", "started")},
            )
            for row in rows
        ]

    def cell_of(self, operation_id: str) -> str | None:
        """The cell that holds `operation_id` (a name or a bare id), or None."""
        ident = operation_id.removeprefix("operations/")
        rows = self._query(
            f"operation {ident}", "SELECT cell FROM btexec.operations WHERE id = %s", [ident]
        )
        return str(rows[0]["cell"]) if rows else None

    def events(self, operation_id: str, after_sequence: int = 0) -> list[EventRecord]:
        """The committed events of one operation, whichever cell ran it, in order."""
        ident = operation_id.removeprefix("operations/")
        name = f"operations/{ident}"
        rows = self._query(
            f"the events of {name}",
            "SELECT first_sequence, count, format, data FROM btexec.event_batches WHERE "
            "operation_id = %s AND last_sequence > %s ORDER BY first_sequence",
            [ident, after_sequence],
        )
        return events_from_rows(name, rows, after_sequence)

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None
        self._checked = False

    def __enter__(self) -> FleetReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

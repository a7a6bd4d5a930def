"""What the fleet page reads from a fleet's PostgreSQL record, without any executive.

Read-only by construction: the session runs with default_transaction_read_only, so the
fleet view cannot write the record even when its login could (give it a read-only login,
e.g. btexec_fleet with pg_read_all_data: deploy/k8s/fleet/postgres.yaml). Autocommit, so
every query sees what the executives have committed by then.

The layout is store/postgres_schema.py's (schema ``btexec``): operations carry their cell,
``cells`` says where each cell's executive listens (``address``, announced at start) and
which advisory lock it holds while it runs (postgres_cells.py). A lock held means that
cell's executive is connected to the record now; PostgreSQL drops it when that session ends
however it ends (kill -9 included), so the page never shows a dead executive as connected.

asyncio (psycopg's AsyncConnection) because the page server's loop must never block: one
connection, one query at a time, reopened after a loss.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import psycopg
from btexec.server.store.postgres_cells import LOCK_CLASS
from btexec.server.store.postgres_schema import SCHEMA
from btexec.v1 import behavior_tree_pb2, executive_pb2
from psycopg import conninfo
from psycopg.rows import dict_row

# Newest first, at most this many operations on the page (the index on create_time, id).
DEFAULT_LIMIT = 500
LIVE = (
    executive_pb2.OPERATION_STATE_ACCEPTED,
    executive_pb2.OPERATION_STATE_RUNNING,
    executive_pb2.OPERATION_STATE_SUSPENDING,
    executive_pb2.OPERATION_STATE_SUSPENDED,
    executive_pb2.OPERATION_STATE_CANCELING,
)

_CELLS = f"""
SELECT c.name, c.address, c.host, c.pid, c.started,
       EXISTS (SELECT 1 FROM pg_locks l
               WHERE l.locktype = 'advisory' AND l.granted AND l.classid::bigint = %s
                 AND l.objid::bigint = c.lock_key AND l.objsubid = 2) AS connected
FROM {SCHEMA}.cells c ORDER BY c.name
"""
_LIVE_COUNTS = f"""
SELECT cell, state, count(*) AS n FROM {SCHEMA}.operations
WHERE state = ANY(%s) GROUP BY cell, state
"""
_OPERATIONS = f"""
SELECT id, cell, tree_name, state, create_time, start_time, end_time, creator,
       failure_reason, failure_message, failure
FROM {SCHEMA}.operations
"""


class FleetRecordError(Exception):
    """The record cannot be read (unreachable, not a btexec fleet record); says which."""


def state_name(value: int) -> str:
    try:
        name = executive_pb2.OperationState.Name(executive_pb2.OperationState.ValueType(value))
        return str(name).removeprefix("OPERATION_STATE_")
    except ValueError:
        return str(value)


def state_value(name: str) -> int:
    """OperationState by short name (RUNNING), or ValueError listing the names."""
    try:
        return int(executive_pb2.OperationState.Value(f"OPERATION_STATE_{name}"))
    except ValueError:
        known = [state_name(v) for v in executive_pb2.OperationState.values() if v]
        raise ValueError(f"unknown state {name!r}; one of {', '.join(known)}") from None


@dataclass
class CellRow:
    name: str
    address: str  # where its executive listens, as it announced at start
    host: str
    pid: int
    started: float | None  # epoch seconds of its executive's last start
    connected: bool  # its executive holds the cell's lock: connected to the record now
    live: dict[str, int]  # live operations by state


def _millis(seconds: float | None) -> float | None:
    return None if seconds is None else seconds * 1000.0


def _failure(row: dict[str, Any]) -> dict[str, Any] | None:
    if row["failure_reason"] is None and not row["failure_message"]:
        return None
    failure = executive_pb2.NodeFailure()
    if row["failure"]:
        try:
            failure.ParseFromString(bytes(row["failure"]))
        except Exception:  # an unreadable detail still leaves the message shown
            failure = executive_pb2.NodeFailure()
    reason = int(row["failure_reason"] or 0)
    reasons = behavior_tree_pb2.FailureReason
    named = reasons.Name(reasons.ValueType(reason)) if reason in reasons.values() else str(reason)
    node = failure.node_name or (f"{failure.tree_id}/{failure.node_id}" if failure.tree_id else "")
    return {
        "node": node,
        "reason": named.removeprefix("FAILURE_REASON_"),
        "message": row["failure_message"] or "",
    }


def operation_json(row: dict[str, Any]) -> dict[str, Any]:
    """One row of the fleet page, in the operations page's shape plus its cell."""
    start, end = _millis(row["start_time"]), _millis(row["end_time"])
    return {
        "id": row["id"],
        "name": f"operations/{row['id']}",
        "cell": row["cell"],
        "tree_name": row["tree_name"],
        "state": state_name(row["state"]),
        "creator": row["creator"] or "",
        "create_time": _millis(row["create_time"]),
        "start_time": start,
        "end_time": end,
        "duration_ms": (end - start) if start is not None and end is not None else None,
        "failure": _failure(row),
    }


class FleetRecord:
    """One read-only connection to the fleet's record."""

    def __init__(self, url: str) -> None:
        try:
            conninfo.conninfo_to_dict(url)
        except psycopg.ProgrammingError as error:
            raise FleetRecordError(f"--fleet-db is not a PostgreSQL URL: {error}") from None
        self.url = url
        self._conn: psycopg.AsyncConnection[dict[str, Any]] | None = None
        self._lock = asyncio.Lock()

    @property
    def where(self) -> str:
        parts = conninfo.conninfo_to_dict(self.url)
        return (
            f"postgresql://{parts.get('host') or 'localhost'}:{parts.get('port') or 5432}/"
            f"{parts.get('dbname') or ''}"
        )  # never the password

    async def _connection(self) -> psycopg.AsyncConnection[dict[str, Any]]:
        if self._conn is None or self._conn.closed:
            self._conn = await psycopg.AsyncConnection.connect(
                self.url,
                autocommit=True,
                row_factory=dict_row,
                connect_timeout=5,
                options="-c default_transaction_read_only=on -c statement_timeout=10000",
                application_name="btexec web --fleet-db",
            )
        return self._conn

    async def _query(self, query: str, parameters: Sequence[Any]) -> list[dict[str, Any]]:
        async with self._lock:
            try:
                conn = await self._connection()
                cursor = await conn.execute(query.encode(), parameters)
                return await cursor.fetchall()
            except psycopg.errors.UndefinedTable:
                raise FleetRecordError(
                    f"{self.where} holds no btexec fleet record (no {SCHEMA}.cells): start an "
                    "executive with --db on it first, or check --fleet-db"
                ) from None
            except psycopg.Error as error:
                await self._drop()
                reason = str(error).strip().splitlines()[0] if str(error).strip() else ""
                raise FleetRecordError(f"{self.where}: {reason or type(error).__name__}") from None

    async def _drop(self) -> None:
        if self._conn is not None:
            with contextlib.suppress(psycopg.Error):
                await self._conn.close()
            self._conn = None

    async def cells(self) -> list[CellRow]:
        rows = await self._query(_CELLS, [LOCK_CLASS])
        counts = await self._query(_LIVE_COUNTS, [list(LIVE)])
        live: dict[str, dict[str, int]] = {}
        for row in counts:
            live.setdefault(row["cell"], {})[state_name(row["state"])] = int(row["n"])
        return [
            CellRow(
                name=row["name"],
                address=row["address"] or "",
                host=row["host"] or "",
                pid=int(row["pid"] or 0),
                started=row["started"],
                connected=bool(row["connected"]),
                live=live.get(row["name"], {}),
            )
            for row in rows
        ]

    async def operations(
        self, states: Sequence[int] = (), cell: str = "", limit: int = DEFAULT_LIMIT
    ) -> list[dict[str, Any]]:
        """Newest first, across cells (or one), optionally of some states."""
        where: list[str] = []
        parameters: list[Any] = []
        if states:
            where.append("state = ANY(%s)")
            parameters.append(list(states))
        if cell:
            where.append("cell = %s")
            parameters.append(cell)
        query = _OPERATIONS + (" WHERE " + " AND ".join(where) if where else "")
        query += " ORDER BY create_time DESC, id DESC LIMIT %s"
        rows = await self._query(query, [*parameters, limit])
        return [operation_json(row) for row in rows]

    async def close(self) -> None:
        async with self._lock:
            await self._drop()

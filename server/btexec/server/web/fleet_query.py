"""What the fleet page reads from a fleet's PostgreSQL record, without any executive: the
store's own cross-cell reader (store/fleet_query.py, shared with `btexec ops --db`), made
safe for the page server's event loop, and its rows as the page's JSON.

The reader is blocking (psycopg, one connection): its calls run in a worker thread, one at a
time (an asyncio lock: every open page's stream shares the one connection), so the loop
never waits on PostgreSQL. A cell is connected to the record while its executive holds the
cell's advisory lock, which PostgreSQL drops when that session ends however it ends (kill -9
included): the page never shows a dead executive as connected.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import psycopg
from btexec.server.store.errors import StoreError
from btexec.server.store.fleet_query import CellStatus, FleetOperation, FleetReader
from btexec.v1 import behavior_tree_pb2, executive_pb2
from btexec.v1.enums import short_name
from psycopg import conninfo

# Newest first, at most this many operations on the page.
DEFAULT_LIMIT = 500
LIVE = (
    executive_pb2.OPERATION_STATE_ACCEPTED,
    executive_pb2.OPERATION_STATE_RUNNING,
    executive_pb2.OPERATION_STATE_SUSPENDING,
    executive_pb2.OPERATION_STATE_SUSPENDED,
    executive_pb2.OPERATION_STATE_CANCELING,
)
T = TypeVar("T")


class FleetRecordError(Exception):
    """The record cannot be read (unreachable, not a btexec record, ...); says which."""


def state_name(value: int) -> str:
    return short_name(executive_pb2.OperationState, value)


def state_value(name: str) -> int:
    """OperationState by short name (RUNNING), or ValueError listing the names."""
    try:
        return int(executive_pb2.OperationState.Value(f"OPERATION_STATE_{name}"))
    except ValueError:
        known = [state_name(v) for v in executive_pb2.OperationState.values() if v]
        raise ValueError(f"unknown state {name!r}; one of {', '.join(known)}") from None


def _reason(value: int | None) -> str:
    return short_name(behavior_tree_pb2.FailureReason, value) if value else ""


def _millis(seconds: float | None) -> float | None:
    return None if seconds is None else seconds * 1000.0


def operation_json(op: FleetOperation) -> dict[str, Any]:
    """One row of the fleet page, in the operations page's shape plus its cell."""
    start, end = _millis(op.start_time), _millis(op.end_time)
    failed = op.failure_reason is not None or op.failure_message
    return {
        "id": op.operation_id,
        "name": op.name,
        "cell": op.cell,
        "tree_name": op.tree_name,
        "state": state_name(op.state),
        "creator": op.creator or "",
        "create_time": _millis(op.create_time),
        "start_time": start,
        "end_time": end,
        "duration_ms": (end - start) if start is not None and end is not None else None,
        "failure": {"reason": _reason(op.failure_reason), "message": op.failure_message or ""}
        if failed
        else None,
    }


@dataclass
class CellRow:
    name: str
    address: str  # where its executive listens, as it announced at start
    host: str
    pid: int
    started: float | None  # epoch seconds of its executive's last start
    connected: bool  # its executive holds the cell's lock: connected to the record now
    live: dict[str, int]  # live operations by state name


def cell_row(cell: CellStatus) -> CellRow:
    return CellRow(
        name=cell.name,
        address=cell.address or "",
        host=cell.host or "",
        pid=int(cell.pid or 0),
        started=cell.started,
        connected=cell.live,
        live={state_name(s): n for s, n in sorted(cell.operations.items()) if s in LIVE and n},
    )


class FleetRecord:
    """The fleet's record for the page: async, one query at a time."""

    def __init__(self, url: str) -> None:
        try:
            conninfo.conninfo_to_dict(url)
        except psycopg.ProgrammingError as error:
            raise FleetRecordError(f"--fleet-db is not a PostgreSQL URL: {error}") from None
        try:
            self._reader = FleetReader(url)
        except StoreError as error:
            raise FleetRecordError(str(error).replace("--db", "--fleet-db", 1)) from None
        self.where = self._reader.where  # never the password
        self._lock = asyncio.Lock()

    async def _call(self, work: Callable[[], T]) -> T:
        async with self._lock:
            try:
                return await asyncio.to_thread(work)
            except StoreError as error:
                await asyncio.to_thread(self._reader.close)  # reopened by the next call
                raise FleetRecordError(str(error)) from None

    async def cells(self) -> list[CellRow]:
        return [cell_row(c) for c in await self._call(self._reader.cells)]

    async def operations(
        self, states: Sequence[int] = (), cell: str = "", limit: int = DEFAULT_LIMIT
    ) -> list[dict[str, Any]]:
        """Newest first, across cells (or one), optionally of some states."""
        found = await self._call(
            lambda: self._reader.operations(cell, states, limit=limit, newest_first=True)
        )
        return [operation_json(op) for op in found]

    async def close(self) -> None:
        async with self._lock:
            await asyncio.to_thread(self._reader.close)

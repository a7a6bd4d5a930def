"""Helpers for the record's tests: records and events built by hand, and the backends.

The store contract (test_store_contract.py and the in-process manager tests) runs on every
backend: `backend` is each of SQLite, PostgreSQL (a real server, tests/support/postgres.py)
and memory; `durable` only the two that keep a record across a restart. The tests of one
backend's own checks (file headers, WAL bound; schema, cells) use `store`/`path` (SQLite)
or `postgres_url` (PostgreSQL).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from btexec.server.events import EventRecord
from btexec.server.store.base import OperationRecord, Store
from btexec.server.store.memory import MemoryStore
from btexec.server.store.sqlite import SqliteStore
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

from tests.support.postgres import SKIPPED as POSTGRES_SKIPPED
from tests.support.postgres import PostgresServer, postgres_server, postgres_url

__all__ = ["postgres_server", "postgres_url"]  # fixtures, for pytest

RUNNING = ex.OPERATION_STATE_RUNNING
SUCCEEDED = ex.OPERATION_STATE_SUCCEEDED
FAILED = ex.OPERATION_STATE_FAILED


def tree(name: str = "t") -> bt.BehaviorTree:
    return bt.BehaviorTree(name=name, root=bt.Node(id=1, name="root", sequence=bt.SequenceNode()))


def record(ident: str, state: int = RUNNING, created: float = 0.0, **kw: object) -> OperationRecord:
    fields: dict[str, Any] = {"tree": tree(ident), "execution": 1, **kw}
    return OperationRecord(
        operation_id=ident, state=state, create_time=created or time.time(), **fields
    )


def events(ident: str, first: int, count: int, execution: int = 1) -> list[EventRecord]:
    """Node events first..first+count-1 of one operation (names and messages vary)."""
    return [
        EventRecord(
            f"operations/{ident}",
            sequence,
            execution,
            "sub" if sequence % 5 == 0 else "",
            sequence % 7 + 1,
            f"node {sequence % 7 + 1} é",
            bt.NodeState.NODE_STATE_RUNNING,
            bt.NodeState.NODE_STATE_SUCCEEDED,
            bt.FAILURE_REASON_SKILL_ERROR if sequence % 11 == 0 else bt.FAILURE_REASON_UNSPECIFIED,
            "boom\x00\n" if sequence % 11 == 0 else "",
            time.time_ns(),
            ex.OPERATION_STATE_UNSPECIFIED,  # a node's event
        )
        for sequence in range(first, first + count)
    ]


@pytest.fixture
def path(tmp_path: Path) -> Path:
    return tmp_path / "var" / "record.db"


@pytest.fixture
def store(path: Path) -> Iterator[SqliteStore]:
    opened = SqliteStore(path)
    yield opened
    opened.close()


class Backend:
    """One kind of record: `open` gives a store on it, again after the last one closed
    (what an executive restarting on the same --db gets)."""

    def __init__(self, name: str, tmp_path: Path, request: pytest.FixtureRequest) -> None:
        self.name = name
        self.path = tmp_path / "var" / "record.db"
        self.url = ""
        self.cell = "cell-a"
        self._memory: MemoryStore | None = None
        self._opened: list[Store] = []
        if name == "postgres":
            server: PostgresServer = request.getfixturevalue("postgres_server")
            self.url = server.create_database()

    @property
    def durable(self) -> bool:
        return self.name != "memory"

    def open(self, cell: str = "", writer_process: bool = True) -> Any:
        """A store on this record (typed Any: each backend has its own extra methods).
        `writer_process=False`: an SQLite record's writes stay in this process, where a
        test can patch them (writer_process.py)."""
        opened: Store
        if self.name == "sqlite":
            opened = SqliteStore(self.path, writer_process=writer_process)
        elif self.name == "postgres":
            from btexec.server.store.postgres import PostgresStore

            opened = PostgresStore(self.url, cell or self.cell)
        else:
            self._memory = self._memory or MemoryStore()  # the record lives with the process
            opened = self._memory
        self._opened.append(opened)
        return opened

    def close_all(self) -> None:
        for opened in self._opened:
            opened.close()


@pytest.fixture(params=["sqlite", "postgres", "memory"])
def backend(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Backend]:
    made = Backend(request.param, tmp_path, request)
    yield made
    made.close_all()


@pytest.fixture(params=["sqlite", "postgres"])
def durable(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Backend]:
    made = Backend(request.param, tmp_path, request)
    yield made
    made.close_all()


def pytest_terminal_summary(terminalreporter: Any) -> None:
    """`make test` says when the PostgreSQL tests did not run, and how to make them run."""
    if POSTGRES_SKIPPED:
        terminalreporter.write_line(POSTGRES_SKIPPED[0], yellow=True)

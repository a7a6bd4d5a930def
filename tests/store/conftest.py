"""Helpers for the SQLite record's tests: records and events built by hand."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from btexec.server.events import EventRecord
from btexec.server.store.base import OperationRecord
from btexec.server.store.sqlite import SqliteStore
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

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
            bt.FAILURE_REASON_SKILL_ERROR if sequence % 11 == 0 else 0,
            "boom\x00\n" if sequence % 11 == 0 else "",
            time.time_ns(),
            0,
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

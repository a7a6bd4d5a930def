"""The SQLite record's write-ahead log stays bounded under writes that never pause.

A PASSIVE checkpoint beside a writer that never pauses never catches up, and SQLite
starts the WAL over only at a write that finds it wholly checkpointed: under load the
file grew by 40-100 KB per operation and never shrank (0.5 GB in 30 s of bench/memory_load.py).
maintenance.py truncates it past a bound, and when the writes stop.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest
from btexec.server.store import maintenance
from btexec.server.store.sqlite import SqliteStore

from .conftest import SUCCEEDED, events, record

CHECKPOINT = 64 << 10  # bytes between checkpoints here, so that the test writes little
BOUND = (maintenance.WAL_BOUND_CHECKPOINTS + 1) * CHECKPOINT
"""The WAL's bound (WAL_BOUND_CHECKPOINTS x CHECKPOINT_BYTES), plus one operation's commit."""


def _wal(path: Path) -> int:
    try:
        return os.stat(f"{path}-wal").st_size
    except FileNotFoundError:
        return 0


def _operations(store: SqliteStore, count: int, first: int = 0) -> None:
    """What the executive writes for small operations: a row, events, the final row."""
    for index in range(first, first + count):
        ident = f"op{index}"
        store.save_operation(record(ident))
        store.append_events(events(ident, 1, 6))
        final = record(ident, SUCCEEDED, end_time=time.time())
        final.last_sequence = 7
        store.commit(events(ident, 7, 1), final)


@pytest.fixture
def small_checkpoints(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(maintenance, "CHECKPOINT_BYTES", CHECKPOINT)
    monkeypatch.setattr(maintenance, "IDLE_SECONDS", 0.2)


@pytest.mark.usefixtures("small_checkpoints")
def test_the_wal_stays_under_its_bound_while_writes_never_pause(tmp_path: Path) -> None:
    path = tmp_path / "record.db"
    store = SqliteStore(path)
    largest = 0
    stop = threading.Event()

    def read() -> None:  # readers too, as the services' reads run beside the writer
        while not stop.is_set():
            store.events("op0")
            store.list_operations(limit=20)

    reader = threading.Thread(target=read)
    reader.start()
    try:
        for round_ in range(40):
            _operations(store, 50, round_ * 50)  # ~2,000 operations, ~40 checkpoints' worth
            largest = max(largest, _wal(path))
    finally:
        stop.set()
        reader.join()
        background = store._background
        truncations, by_writer = background.truncations, background.writer_truncations
        hold = background.longest_hold
        store.close()
    print(f"WAL at most {largest / 1e3:.0f} KB; {truncations} truncations ({by_writer} by the")
    print(f"writer); the writer waited for one at most {hold * 1e3:.1f} ms")
    assert truncations > 0
    assert largest <= BOUND, f"the WAL grew to {largest} bytes (bound {BOUND})"


@pytest.mark.usefixtures("small_checkpoints")
def test_the_wal_is_emptied_once_writes_stop(tmp_path: Path) -> None:
    path = tmp_path / "record.db"
    store = SqliteStore(path)
    try:
        _operations(store, 20)  # less than a checkpoint's worth: only the idle rule empties it
        assert _wal(path) > 0
        deadline = time.monotonic() + 30  # generous: IDLE_SECONDS is 0.2 here
        while _wal(path) > 0:
            assert time.monotonic() < deadline, f"the WAL still holds {_wal(path)} bytes"
            time.sleep(0.02)
        _operations(store, 5, 20)  # the record goes on as before, every write kept
        assert [e.sequence for e in store.events("op24")] == list(range(1, 8))
        assert len(store.list_operations(limit=100)) == 25
    finally:
        store.close()

"""Benchmark: events written per second by the SQLite record, by batch size.

The executive commits a batch per event-loop turn: one event when a skill call
returns, tens of thousands when a tree of control-flow nodes runs without
waiting. Each batch is one transaction (WAL, synchronous=NORMAL). For
comparison, the same events as one row each through sqlite-utils' insert_all
(the library's fastest path) and through raw executemany. The ratio is the
record's µs per event over insert_all's, at 1,000-event batches.

    .venv/bin/python bench/store_events.py [--events 30000]
"""

from __future__ import annotations

import argparse
import sqlite3
import statistics
import tempfile
import time
from pathlib import Path

from btexec.server.events import EventRecord
from btexec.server.store.sqlite import SqliteStore
from sqlite_utils import Database

TARGET = 0.25
COLUMNS = EventRecord._fields


def make_events(operation: str, first: int, count: int) -> list[EventRecord]:
    return [
        EventRecord(
            operation, s, 1, "", s % 500 + 1, f"node {s % 500}", 2, 4, 0, "", time.time_ns(), 0
        )
        for s in range(first, first + count)
    ]


def record_rate(folder: Path, batch: int, total: int) -> tuple[float, float]:
    """(events/s, µs per commit) through SqliteStore.append_events."""
    store = SqliteStore(folder / f"record-{batch}.db")
    batches = [make_events("operations/bench", s, batch) for s in range(1, total + 1, batch)]
    started = time.perf_counter()
    for events in batches:
        store.append_events(events)
    elapsed = time.perf_counter() - started
    store.close()
    return total / elapsed, elapsed / len(batches) * 1e6


def rows_rate(folder: Path, batch: int, total: int, raw: bool) -> float:
    """events/s with one row per event (what the record avoids)."""
    conn = sqlite3.connect(folder / f"rows-{batch}-{raw}.db", check_same_thread=False)
    db = Database(conn)
    db.enable_wal()
    db.execute("PRAGMA synchronous = NORMAL")
    table = db.table("events")
    table.create(
        {name: int if name != "operation" else str for name in COLUMNS},
        pk=("operation", "sequence"),
    )
    batches = [make_events("operations/bench", s, batch) for s in range(1, total + 1, batch)]
    insert = f"INSERT INTO events VALUES ({', '.join('?' * len(COLUMNS))})"
    started = time.perf_counter()
    for events in batches:
        with db.atomic():
            if raw:
                conn.executemany(insert, events)
            else:
                table.insert_all([dict(zip(COLUMNS, e, strict=True)) for e in events])
    elapsed = time.perf_counter() - started
    conn.close()
    return total / elapsed


def read_rate(folder: Path, total: int) -> float:
    store = SqliteStore(folder / "read.db")
    for start in range(1, total + 1, 1000):
        store.append_events(make_events("operations/r", start, 1000))
    times = []
    for _ in range(5):
        started = time.perf_counter()
        assert len(store.events("r")) == total
        times.append(time.perf_counter() - started)
    store.close()
    return total / statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--events", type=int, default=30_000)
    args = parser.parse_args()
    total = args.events
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        print(f"{total} events per case; one transaction per batch")
        print(
            f"{'batch':>7} {'record ev/s':>12} {'us/commit':>10} {'rows raw ev/s':>14} "
            f"{'rows insert_all ev/s':>21}"
        )
        ratio = 0.0
        for batch in (1, 10, 100, 1000, 10_000, total):
            count = min(total, 3000) if batch == 1 else total
            ours, per_commit = record_rate(folder, batch, count)
            raw = rows_rate(folder, batch, count, raw=True)
            library = rows_rate(folder, batch, count, raw=False)
            print(f"{batch:>7} {ours:>12,.0f} {per_commit:>10.1f} {raw:>14,.0f} {library:>21,.0f}")
            if batch == 1000:
                ratio = library / ours
        print(f"reading {total} stored events: {read_rate(folder, total):,.0f} events/s")
    print(f"bench store_events: ratio {ratio:.2f} (target {TARGET})")


if __name__ == "__main__":
    main()

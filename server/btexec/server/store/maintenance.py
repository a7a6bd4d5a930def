"""The store's background thread: WAL checkpoints, the WAL's bound, and late final trees."""

from __future__ import annotations

import contextlib
import logging
import os
import sqlite3
import threading
import time
from typing import TYPE_CHECKING

from btexec.server.store.errors import StoreError

if TYPE_CHECKING:
    from btexec.server.store.sqlite import SqliteStore

LATE_TREE_DELAY = 0.05
"""Seconds after the run's last events are committed before its final tree is written."""
CHECKPOINT_BYTES = 4 << 20
"""Roughly how much is written to the WAL between two checkpoints (SQLite's own default)."""
WAL_LIMIT_CHECKPOINTS = 2
"""The background thread truncates the WAL once it holds more than this many
CHECKPOINT_BYTES (see Background)."""
WAL_BOUND_CHECKPOINTS = 4
"""The WAL's bound, in CHECKPOINT_BYTES (16 MB): past it the writer truncates the WAL itself
after its commit, when the background thread did not keep up."""
IDLE_SECONDS = 1.0
"""After this long without a write, the WAL is truncated to nothing."""
TRUNCATE_BUSY_MS = 200
"""How long a truncating checkpoint waits for readers to leave the WAL before giving up (the
next one tries again); the writer waits as long at most."""

log = logging.getLogger("btexec.server.store.sqlite")  # the store's logger, as before the split


def wal_size_limit() -> int:
    """The writer's journal_size_limit: a WAL started over in place (a RESTART checkpoint)
    that had grown past this is cut back to it at the next commit."""
    return WAL_LIMIT_CHECKPOINTS * CHECKPOINT_BYTES


class Background:
    """The store's second thread: WAL checkpoints and final trees, off the writer's path.

    SQLite would otherwise checkpoint inside whichever commit crosses 1000 pages,
    fsyncs included (tens of ms here), and the events of that commit would wait for
    it; a PASSIVE checkpoint on its own connection runs beside the writer without
    blocking it. A run's final tree (400 KB for 10,000 nodes) is written
    LATE_TREE_DELAY after its last events are committed, so the watchers waiting
    for those events do not wait for the tree too (the writer also writes it first
    thing at its next write, and at close).

    The WAL's bound. A PASSIVE checkpoint beside a writer that never pauses never catches
    up with it, and SQLite starts the WAL over only at a write that finds it wholly
    checkpointed: under load the file grew by 40-100 KB per operation (0.5 GB in 30 s of
    bench/memory_load.py) and never shrank. So once the WAL holds more than
    `wal_size_limit()`, a RESTART checkpoint runs with the store's write lock held (the
    PASSIVE one before it copied nearly everything, so the writer waits only for the rest;
    `longest_hold`) and the next write starts the WAL over from its beginning, in place; after
    IDLE_SECONDS without a write a TRUNCATE checkpoint empties it. Should this thread fall
    behind a fast writer (it competes for the GIL), the writer truncates the WAL itself once
    it passes WAL_BOUND_CHECKPOINTS x CHECKPOINT_BYTES (16 MB), the bound the file keeps to.
    """

    def __init__(self, store: SqliteStore) -> None:
        self._store = store
        self._pending = 0
        self._checkpoint_due = False
        self._trees_due = False
        self._unsettled = False  # written to since the WAL was last truncated
        self._last_write = 0.0
        self._wake = threading.Event()
        # One checkpoint at a time, taken after the write lock when both are held.
        self._checkpointing = threading.Lock()
        self._stopping = False
        self.truncations = 0
        self.writer_truncations = 0  # of those, by the writer itself (past the bound)
        self.longest_hold = 0.0  # seconds the writer waited for a truncating checkpoint
        self._thread = threading.Thread(target=self._work, name="store-background", daemon=True)
        self._thread.start()

    def wrote(self, size: int, conn: sqlite3.Connection) -> None:
        """Called by the writer after each commit (write lock held), with its connection."""
        if self.wal_bytes() > WAL_BOUND_CHECKPOINTS * CHECKPOINT_BYTES and not conn.in_transaction:
            self._truncate_here(conn)
        self._pending += size
        self._last_write = time.monotonic()
        if not self._unsettled:
            self._unsettled = True
            self._wake.set()  # the idle timer starts
        if self._pending >= CHECKPOINT_BYTES:
            self._pending = 0
            self._checkpoint_due = True
            self._wake.set()

    def soon(self) -> None:
        """Final trees are ready to be written."""
        self._trees_due = True
        self._wake.set()

    def _work(self) -> None:
        conn = sqlite3.connect(
            self._store.path, timeout=TRUNCATE_BUSY_MS / 1000, check_same_thread=False
        )
        try:
            while True:
                idle_in = None
                if self._unsettled:
                    idle_in = max(self._last_write + IDLE_SECONDS - time.monotonic(), 0.0)
                woke = self._wake.wait(idle_in)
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
                    self._checkpoint(conn, "PASSIVE")
                    if self.wal_bytes() > wal_size_limit():
                        self._truncate(conn, "RESTART")
                elif not woke and self._unsettled and self._idle():
                    self._truncate(conn, "TRUNCATE")
        finally:
            conn.close()

    def _idle(self) -> bool:
        return time.monotonic() - self._last_write >= IDLE_SECONDS

    def wal_bytes(self) -> int:
        """The WAL file's size (0 when there is none)."""
        try:
            return os.stat(self._store.path + "-wal").st_size
        except OSError:
            return 0

    def _checkpoint(self, conn: sqlite3.Connection, mode: str) -> bool:
        """One checkpoint; True when it completed (no reader or writer in the way)."""
        with self._checkpointing:  # SQLite refuses a second one at once (SQLITE_BUSY)
            try:
                busy = conn.execute(f"PRAGMA wal_checkpoint({mode})").fetchone()[0]
            except sqlite3.Error as error:  # the next one will try again
                log.warning("checkpoint of %s failed: %s", self._store.path, error)
                return False
        return not busy

    def _truncate(self, conn: sqlite3.Connection, mode: str) -> None:
        """Checkpoint everything so that the WAL starts over, the writer waiting meanwhile.

        Under load (RESTART) the next write starts the file over from its beginning, in
        place, cut to `wal_size_limit()` if it grew past it; when writes have stopped
        (TRUNCATE) it is emptied. Under bench/load.py's 30 x 1 load the writer waited
        7-12 ms (median) for a RESTART against 22-32 ms for a TRUNCATE, which also cut the
        file to nothing only for the writes to grow it again block by block, and the WAL
        no longer reached the bound where the writer truncates it itself (47-80 ms each,
        2-11 times in 15 s)."""
        store = self._store
        with store._write_lock:
            if store._closed:
                return
            began = time.perf_counter()
            self._unsettled = False  # a write from now on restarts the idle timer
            done = self._checkpoint(conn, mode)
            held = time.perf_counter() - began
        self.longest_hold = max(self.longest_hold, held)
        if done:
            self.truncations += 1
        else:
            self._unsettled = True  # readers were in the way: try again when idle

    def _truncate_here(self, conn: sqlite3.Connection) -> None:
        """The bound: the writer truncates the WAL on its own connection, now."""
        began = time.perf_counter()
        busy_ms = conn.execute("PRAGMA busy_timeout").fetchone()[0]
        conn.execute(f"PRAGMA busy_timeout = {TRUNCATE_BUSY_MS}")  # readers: not for long
        try:
            if self._checkpoint(conn, "TRUNCATE"):
                self.truncations += 1
                self.writer_truncations += 1
        finally:
            conn.execute(f"PRAGMA busy_timeout = {busy_ms}")
        self.longest_hold = max(self.longest_hold, time.perf_counter() - began)

    def close(self) -> None:
        self._stopping = True
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join()

"""The store's background thread: WAL checkpoints and late final trees."""

from __future__ import annotations

import contextlib
import logging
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

log = logging.getLogger("btexec.server.store.sqlite")  # the store's logger, as before the split


class Background:
    """The store's second thread: WAL checkpoints and final trees, off the writer's path.

    SQLite would otherwise checkpoint inside whichever commit crosses 1000 pages,
    fsyncs included (tens of ms here), and the events of that commit would wait for
    it; a PASSIVE checkpoint on its own connection runs beside the writer without
    blocking it. A run's final tree (400 KB for 10,000 nodes) is written
    LATE_TREE_DELAY after its last events are committed, so the watchers waiting
    for those events do not wait for the tree too (the writer also writes it first
    thing at its next write, and at close).
    """

    def __init__(self, store: SqliteStore) -> None:
        self._store = store
        self._pending = 0
        self._checkpoint_due = False
        self._trees_due = False
        self._wake = threading.Event()
        self._stopping = False
        self._thread = threading.Thread(target=self._work, name="store-background", daemon=True)
        self._thread.start()

    def wrote(self, size: int) -> None:
        """Called by the writer after each commit."""
        self._pending += size
        if self._pending >= CHECKPOINT_BYTES:
            self._pending = 0
            self._checkpoint_due = True
            self._wake.set()

    def soon(self) -> None:
        """Final trees are ready to be written."""
        self._trees_due = True
        self._wake.set()

    def _work(self) -> None:
        conn = sqlite3.connect(self._store.path, timeout=10.0, check_same_thread=False)
        try:
            while True:
                self._wake.wait()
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
                    try:
                        conn.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchall()
                    except sqlite3.Error as error:  # the next one will try again
                        log.warning("checkpoint of %s failed: %s", self._store.path, error)
        finally:
            conn.close()

    def close(self) -> None:
        self._stopping = True
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join()

"""One thread that performs every store write, in order, off the event loop.

Event batches (with the operation row they carry, if any) and created rows
report back to the loop once committed, so the executive answers only for what
the record holds; a failed write is reported to `on_error` with the operation
it concerned, so the executive can fail that operation with a clear reason.
After a failed batch, that operation's later batches are dropped until
`resume` (the executive renumbers its events from the last committed one).
"""

from __future__ import annotations

import asyncio
import logging
import queue
import threading
from collections.abc import Callable, Mapping
from typing import Any

from btexec.server.events import EventRecord
from btexec.server.store.base import OperationRecord, Store
from google.protobuf import any_pb2

log = logging.getLogger(__name__)

ErrorHandler = Callable[[str, Exception], None]


class StoreWriter:
    def __init__(self, store: Store, on_error: ErrorHandler | None = None) -> None:
        self.store = store
        self._on_error = on_error
        self._loop = asyncio.get_running_loop()
        self._failed: set[str] = set()  # operations whose events stopped being recorded
        self._jobs: queue.SimpleQueue[Callable[[], None] | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._work, name="store-writer", daemon=True)
        self._thread.start()

    def _work(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            job()

    def _report(self, operation: str, error: Exception) -> None:
        log.error("store write for %s failed: %s", operation, error)
        if self._on_error is not None:
            self._loop.call_soon_threadsafe(self._on_error, operation, error)

    def commit_events(
        self,
        batch: list[EventRecord],
        done: Callable[[int], None],
        row: OperationRecord | None = None,
    ) -> None:
        """Commit a batch, and with it (one transaction) the row of a state it holds."""
        operation = batch[0].operation
        store = self.store

        def job() -> None:
            if operation in self._failed:
                return  # after a failed batch, later ones would leave a gap in the record
            try:
                if row is None:
                    store.append_events(batch)
                else:
                    store.commit(batch, row)
            except Exception as error:
                self._failed.add(operation)
                self._report(operation, error)
                return
            self._loop.call_soon_threadsafe(done, batch[-1].sequence)

        self._jobs.put(job)

    def resume(self, operation: str) -> None:
        """The operation's batches queued from now on are written again (after a failure)."""
        self._jobs.put(lambda: self._failed.discard(operation))

    def _write(
        self, operation: str, call: Callable[[], Any], done: Callable[[], None] | None = None
    ) -> None:
        """Queue a write; its failure is reported to the operation it concerns, and `done`
        is called on the loop after it either way (after the failure's report)."""

        def job() -> None:
            try:
                call()
            except Exception as error:
                self._report(operation, error)
            if done is not None:
                self._loop.call_soon_threadsafe(done)

        self._jobs.put(job)

    def save_operation(
        self, record: OperationRecord, done: Callable[[], None] | None = None
    ) -> None:
        """A row on its own (a created operation); state changes come with their events."""
        self._write(
            f"operations/{record.operation_id}", lambda: self.store.save_operation(record), done
        )

    def save_blackboard(
        self, operation_id: str, execution: int, values: Mapping[str, any_pb2.Any]
    ) -> None:
        self._write(
            f"operations/{operation_id}",
            lambda: self.store.save_blackboard(operation_id, execution, values),
        )

    def run(self, call: Callable[[], Any]) -> None:
        """Any other write (delete, prune) in order with the rest; a failure is logged."""

        def job() -> None:
            try:
                call()
            except Exception as error:
                log.error("store job failed: %s", error)

        self._jobs.put(job)

    async def drain(self) -> None:
        """Wait until every job queued so far is done."""
        done = asyncio.Event()

        def signal() -> None:
            self._loop.call_soon_threadsafe(done.set)

        self._jobs.put(signal)
        await done.wait()

    async def close(self) -> None:
        await self.drain()
        self._jobs.put(None)
        await asyncio.to_thread(self._thread.join)
        self.store.close()

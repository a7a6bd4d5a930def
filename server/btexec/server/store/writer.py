"""Every store write, in order, off the event loop: the record writer.

Event batches (with the operation row they carry, if any) and created rows
report back to the loop once committed, so the executive answers only for what
the record holds; a failed write is reported to `on_error` with the operation
it concerned, so the executive can fail that operation with a clear reason.
After a failed batch, that operation's later batches are dropped until
`resume` (the executive renumbers its events from the last committed one).

Where the writes run: an SQLite file's in a process of their own
(writer_process.py: the loop sends them over a pipe, with no thread of this
process waiting for the GIL), a plain memory store's at once on the loop, any
other store's (PostgreSQL, a test's) on one thread here. The same WriteRunner
groups and commits them in each case.
"""

from __future__ import annotations

import asyncio
import functools
import logging
import queue
import threading
from collections.abc import Callable, Mapping
from typing import Any, Concatenate, ParamSpec, Protocol, TypeVar

from btexec.server.events import EventRecord
from btexec.server.store.base import BlackboardSave, OperationRecord, Store
from btexec.server.store.memory import MemoryStore
from google.protobuf import any_pb2

log = logging.getLogger(__name__)
P = ParamSpec("P")
R = TypeVar("R")

ErrorHandler = Callable[[str, Exception], object]


MAX_GROUP = 256
"""The most event batches one transaction commits (WriteRunner._commit_group)."""


class _Commit:
    """A queued batch (and the row of a state it holds); called, it commits on its own."""

    __slots__ = ("batch", "done", "dropped", "row", "writer")

    def __init__(
        self,
        writer: WriteRunner,
        batch: list[EventRecord],
        done: Callable[[int], object],
        row: OperationRecord | None,
        dropped: Callable[[], object] | None = None,
    ) -> None:
        self.writer, self.batch, self.done, self.row = writer, batch, done, row
        self.dropped = dropped

    def __call__(self) -> None:
        writer, batch = self.writer, self.batch
        operation = batch[0].operation
        if operation in writer._failed:
            self.drop()
            return  # after a failed batch, later ones would leave a gap in the record
        try:
            if self.row is None:
                writer.store.append_events(batch)
            else:
                writer.store.commit(batch, self.row)
        except Exception as error:
            writer._failed.add(operation)
            writer._report(operation, error)
            self.drop()
            return
        writer._tell(self.done, batch[-1].sequence)

    def drop(self) -> None:
        """Not written (it failed, or came after a failure): `done` is never called, and
        `dropped` is told instead, if given (the writer process's parent then stops
        holding the batch's callback)."""
        if self.dropped is not None:
            self.writer._tell(self.dropped)


class _Inline:
    """The plain memory store's jobs, run at once on the loop: its writes take microseconds
    and never block, and the hop to a thread and back cost more than the write (a
    100-node run waited ~1-3 ms for its last commit on this loaded 2-core machine,
    bench/control_flow.py). Done callbacks still come on a later loop turn, as from the
    thread. A subclass of it (a test's held or failing store) keeps the thread."""

    def put(self, job: Callable[[], None] | None) -> None:
        if job is not None:
            job()


class _RecordWrite:
    """A created row or a blackboard to keep: one of an operation's writes that a group
    takes into its transaction (Store.commit_group), like a batch, when nothing else waits
    in the group; called, it is written on its own. Under the 30 x 1 load these were two
    transactions per operation, each with the GIL to win back from the busy loop for every
    statement: 2,132 of them took 7.8 s of the writer's 15 s (instrumented bench/load.py)."""

    __slots__ = ("blackboard", "created", "done", "operation", "writer")

    def __init__(
        self,
        writer: WriteRunner,
        operation: str,
        created: OperationRecord | None = None,
        blackboard: BlackboardSave | None = None,
        done: Callable[[], object] | None = None,
    ) -> None:
        self.writer, self.operation, self.done = writer, operation, done
        self.created, self.blackboard = created, blackboard

    def __call__(self) -> None:
        writer = self.writer
        try:
            if self.created is not None:
                writer.store.save_operation(self.created)
            if self.blackboard is not None:
                writer.store.save_blackboard(*self.blackboard)
        except Exception as error:
            # As after a failed batch: the operation's later batches are not written until
            # the executive has renumbered them (resume), or the record would go on past a
            # write it lacks (a run recorded SUCCEEDED whose executive said FAILED).
            writer._failed.add(self.operation)
            writer._report(self.operation, error)
        if self.done is not None:
            writer._tell(self.done)


class _OperationJob:
    """A job that is part of one operation's writes (its resume after a failure, or a
    record write that could not join a group): that operation's batches queued after it
    wait for it."""

    __slots__ = ("call", "operation")

    def __init__(self, operation: str, call: Callable[[], None]) -> None:
        self.operation, self.call = operation, call

    def __call__(self) -> None:
        self.call()


class _Barrier:
    """A callback for the loop once every write queued before it is committed (`after`):
    it writes nothing, so the record writes queued after it may still join the group it
    waits behind."""

    __slots__ = ("call", "tell")

    def __init__(self, tell: Callable[..., object], call: Callable[[], object]) -> None:
        self.tell, self.call = tell, call

    def __call__(self) -> None:
        self.tell(self.call)


class _StoreCall:
    """A Store method, by name, in order with the writes (a delete, a prune, the audit, a
    registered tree): by name, so that the writer process can call its own store's. Its
    result, or its error, is told to `settle` as (result, error)."""

    __slots__ = ("args", "method", "settle", "writer")

    def __init__(
        self,
        writer: WriteRunner,
        method: str,
        args: tuple[Any, ...],
        settle: Callable[[Any, Exception | None], object],
    ) -> None:
        self.writer, self.method, self.args, self.settle = writer, method, args, settle

    def __call__(self) -> None:
        writer = self.writer
        try:
            result = getattr(writer.store, self.method)(*self.args)
        except Exception as error:  # the store's errors name the file
            writer._tell(self.settle, None, error)
            return
        writer._tell(self.settle, result, None)


class _LoopCalls:
    """Calls for the loop from the writer thread, run in the order told, with one wake-up
    for all those told until the loop runs them. Each wake-up is a write to the loop's
    self-pipe, and each such system call costs the writer thread the GIL, won back from the
    busy loop (see sqlite_group.py); under load the loop is slower to run them than the
    writer is to tell them, so most need none."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._lock = threading.Lock()
        self._calls: list[tuple[Callable[..., object], tuple[Any, ...]]] = []

    def __call__(self, call: Callable[..., object], *args: Any) -> None:
        with self._lock:
            self._calls.append((call, args))
            if len(self._calls) > 1:
                return  # the wake-up for the first is on its way
        self._loop.call_soon_threadsafe(self._run)

    def _run(self) -> None:
        with self._lock:
            calls, self._calls = self._calls, []
        for call, args in calls:
            try:
                call(*args)
            except Exception as error:  # as the loop would for a callback of its own
                self._loop.call_exception_handler(
                    {"message": f"store writer callback {call!r} failed", "exception": error}
                )


def _nothing() -> None:
    """Stands for 'no further job' in WriteRunner.work."""


_NOTHING = _nothing


def _report_all(dones: list[tuple[Callable[..., object], tuple[int, ...]]]) -> None:
    for done, arguments in dones:
        done(*arguments)


class OperationRecorder:
    """The store writer as an operation's recorder, the first of its log's subscribers
    (events.EventSubscriber): each batch, with the row of the last state change in it, is
    queued for the writer's thread, and `committed` (EventLog.committed) is called on the
    loop once it is, so the log shows it to the other subscribers only then."""

    __slots__ = ("_committed", "_take_row", "_writer")

    def __init__(
        self,
        writer: StoreWriter,
        take_row: Callable[[], OperationRecord | None],
        committed: Callable[[int], None],
    ) -> None:
        self._writer, self._take_row, self._committed = writer, take_row, committed

    def on_events(self, batch: list[EventRecord]) -> None:
        row = self._take_row()
        if row is not None:
            row.last_sequence = batch[-1].sequence  # the row's events end with this batch
        self._writer.commit_events(batch, self._committed, row)

    def on_close(self) -> None:
        """Nothing to do: the end's row was committed with its batch."""


class JobQueue(Protocol):
    """Where a WriteRunner takes its jobs from, in order; None means stop."""

    def get(self) -> Callable[[], None] | None: ...

    def get_nowait(self) -> Callable[[], None] | None:
        """The next job, or queue.Empty if none is there yet."""
        ...


class WriteRunner:
    """The writes' side: takes jobs in order, groups them, commits them, and tells what
    became of each (`tell`: to the loop from this process's thread, or over the pipe from
    the writer process)."""

    def __init__(
        self, store: Store, tell: Callable[..., object], on_error: ErrorHandler | None
    ) -> None:
        self.store = store
        self._tell = tell
        self._on_error = on_error
        self._failed: set[str] = set()  # operations whose events stopped being recorded

    def work(self, jobs: JobQueue) -> None:
        """Jobs in order, except that a group of batches is not cut by the other jobs
        queued among them: those wait until the group is committed, then run in their
        order. Under the 30 x 1 load about one job in ten was such a job, and cutting the
        group there kept groups ~9 batches long with ~250 jobs waiting behind them
        (instrumented bench/load.py).

        A group takes every batch queued, several of one operation too, the rows that come
        with them (one per operation), and the created rows and blackboards queued
        (_RecordWrite), all in one transaction (Store.commit_group). A record write queued
        after a deferred job that may write (a delete, a prune, the audit) is deferred too,
        so a delete and a save of one operation keep their order; a barrier (`after`, a
        drain) writes nothing and lets later writes join. A deferred job of one operation
        (its resume, or such a record write) stops that operation's later batches from
        joining, so each operation's writes keep their order."""
        grouping = self.store.group_commit
        job = jobs.get()
        while True:
            if job is _NOTHING:
                job = jobs.get()
            group: list[_Commit | _RecordWrite] = []
            deferred: list[Callable[[], None]] = []
            with_row: set[str] = set()  # operations whose row the group holds (one each)
            blocked: set[str] = set()  # operations with a deferred job: no later batches
            writes_deferred = 0  # deferred jobs that may write (not barriers)
            while grouping and job is not None and job is not _NOTHING:
                if type(job) is _Commit:
                    operation = job.batch[0].operation
                    if len(group) >= MAX_GROUP or operation in blocked:
                        break
                    if job.row is not None:
                        if operation in with_row:
                            break
                        with_row.add(operation)
                    group.append(job)
                elif type(job) is _RecordWrite and writes_deferred == 0:
                    if len(group) >= MAX_GROUP or job.operation in blocked:
                        break
                    group.append(job)
                elif not group or len(deferred) >= MAX_GROUP:
                    break  # nothing to wait behind: it runs now, as it comes
                else:
                    deferred.append(job)
                    if type(job) is _OperationJob or type(job) is _RecordWrite:
                        blocked.add(job.operation)
                    if type(job) is not _Barrier:
                        writes_deferred += 1
                try:
                    job = jobs.get_nowait()
                except queue.Empty:
                    job = _NOTHING
            if group:
                self._commit_group(group)
                for later in deferred:
                    later()
                continue  # `job` (not taken, or none yet) comes next
            if job is None:
                return
            job()
            job = jobs.get()

    def _commit_group(self, group: list[_Commit | _RecordWrite]) -> None:
        """Event batches queued together (of any operations), committed in one transaction
        and reported to the loop in one call: under load (30 operations whose skills return
        at once) a transaction and a loop wake-up per batch kept this thread and the loop
        handing the GIL back and forth, and events waited their turn (bench/load.py). If the
        group fails, its batches are retried one by one, so only the failing operation's
        are lost (a store's append is all or nothing), and an operation's batches after its
        failing one are not written (a gap). Only stores that say so (`group_commit`) are
        grouped; what a group holds is `work`'s to say. Its created rows and blackboards
        (_RecordWrite) go in the same transaction, and are retried one by one too."""
        failed = self._failed
        live: list[_Commit | _RecordWrite] = []
        for job in group:
            if type(job) is _Commit and job.batch[0].operation in failed:
                job.drop()
            else:
                live.append(job)
        if len(live) <= 1:
            for job in live:
                job()
            return
        commits = [job for job in live if type(job) is _Commit]
        writes = [job for job in live if type(job) is _RecordWrite]
        try:
            if writes or any(commit.row is not None for commit in commits):
                self.store.commit_group(
                    [(commit.batch, commit.row) for commit in commits],
                    [write.created for write in writes if write.created is not None],
                    [write.blackboard for write in writes if write.blackboard is not None],
                )
            else:
                self.store.append_events([event for commit in commits for event in commit.batch])
        except Exception:
            for job in live:
                job()
            return
        dones: list[tuple[Callable[..., object], tuple[int, ...]]] = []
        for job in live:
            if type(job) is _Commit:
                dones.append((job.done, (job.batch[-1].sequence,)))
            elif job.done is not None:
                dones.append((job.done, ()))
        self._tell(_report_all, dones)

    def resume(self, operation: str) -> None:
        """The operation's batches are written again (its _OperationJob, in order)."""
        self._failed.discard(operation)

    def _report(self, operation: str, error: Exception) -> None:
        log.error("store write for %s failed: %s", operation, error)
        if self._on_error is not None:
            self._tell(self._on_error, operation, error)


class _LocalWrites:
    """The writes in this process: on one thread of their own (PostgreSQL, a test's store),
    or at once on the loop for a plain memory store (_Inline)."""

    def __init__(
        self, store: Store, on_error: ErrorHandler | None, loop: asyncio.AbstractEventLoop
    ) -> None:
        self._thread: threading.Thread | None = None
        # What the runner tells the loop, in order: from the thread through _LoopCalls
        # (one wake-up for all it told meanwhile); from an inline job, already on the loop,
        # it is only queued.
        if type(store) is MemoryStore:
            self.runner = WriteRunner(store, loop.call_soon, on_error)
            self._jobs: queue.SimpleQueue[Callable[[], None] | None] | _Inline = _Inline()
        else:
            self.runner = WriteRunner(store, _LoopCalls(loop), on_error)
            jobs: queue.SimpleQueue[Callable[[], None] | None] = queue.SimpleQueue()
            self._jobs = jobs
            self._thread = threading.Thread(
                target=self.runner.work, args=(jobs,), name="store-writer", daemon=True
            )
            self._thread.start()

    def commit(
        self, batch: list[EventRecord], done: Callable[[int], None], row: OperationRecord | None
    ) -> None:
        self._jobs.put(_Commit(self.runner, batch, done, row))

    def record(
        self,
        operation: str,
        created: OperationRecord | None,
        blackboard: BlackboardSave | None,
        done: Callable[[], None] | None,
    ) -> None:
        self._jobs.put(_RecordWrite(self.runner, operation, created, blackboard, done))

    def resume(self, operation: str) -> None:
        self._jobs.put(_OperationJob(operation, functools.partial(self.runner.resume, operation)))

    def call(
        self, method: str, args: tuple[Any, ...], settle: Callable[[Any, Exception | None], None]
    ) -> None:
        self._jobs.put(_StoreCall(self.runner, method, args, settle))

    def barrier(self, call: Callable[[], object]) -> None:
        self._jobs.put(_Barrier(self.runner._tell, call))

    async def close(self) -> None:
        self._jobs.put(None)
        if self._thread is not None:
            await asyncio.to_thread(self._thread.join)


class _Writes(Protocol):
    """Where StoreWriter sends its jobs: _LocalWrites, or writer_process.WriterProcess."""

    def commit(
        self, batch: list[EventRecord], done: Callable[[int], None], row: OperationRecord | None
    ) -> None: ...

    def record(
        self,
        operation: str,
        created: OperationRecord | None,
        blackboard: BlackboardSave | None,
        done: Callable[[], None] | None,
    ) -> None: ...

    def resume(self, operation: str) -> None: ...

    def call(
        self, method: str, args: tuple[Any, ...], settle: Callable[[Any, Exception | None], None]
    ) -> None: ...

    def barrier(self, call: Callable[[], object]) -> None: ...

    async def close(self) -> None: ...


def _settle(future: asyncio.Future[Any], result: Any, error: Exception | None) -> None:
    if future.done():
        return
    if error is not None:
        future.set_exception(error)
    else:
        future.set_result(result)


def _logged(future: asyncio.Future[Any]) -> None:
    if not future.cancelled() and future.exception() is not None:
        log.error("store job failed: %s", future.exception())


class StoreWriter:
    """The loop's side of the record writer: what the executive asks to be written, in
    order; the writes run elsewhere (module docstring)."""

    def __init__(
        self, store: Store, on_error: ErrorHandler | None = None, *, process: bool | None = None
    ) -> None:
        """`process`: the writes in a writer process (writer_process.py), which the store
        must allow (`process_writer`); by default whenever it does."""
        self.store = store
        self._loop = asyncio.get_running_loop()
        path = _process_writer(store)
        if process and path is None:
            raise ValueError(f"{type(store).__name__} cannot be written by a writer process")
        self._writes: _Writes
        if path is not None and process is not False:
            from btexec.server.store.writer_process import WriterProcess

            self._writes = WriterProcess(path, on_error, self._loop)
        else:
            self._writes = _LocalWrites(store, on_error, self._loop)

    def commit_events(
        self,
        batch: list[EventRecord],
        done: Callable[[int], None],
        row: OperationRecord | None = None,
    ) -> None:
        """Commit a batch, and with it (one transaction) the row of a state it holds."""
        self._writes.commit(batch, done, row)

    def recorder(
        self, take_row: Callable[[], OperationRecord | None], committed: Callable[[int], None]
    ) -> OperationRecorder:
        """An operation's recorder (an EventSubscriber, events.py) writing through this."""
        return OperationRecorder(self, take_row, committed)

    def resume(self, operation: str) -> None:
        """The operation's batches queued from now on are written again (after a failure)."""
        self._writes.resume(operation)

    def save_operation(
        self, record: OperationRecord, done: Callable[[], None] | None = None
    ) -> None:
        """A row on its own (a created operation); state changes come with their events.
        Its failure is reported to the operation; `done` is called on the loop after it
        either way (after the failure's report)."""
        self._writes.record(f"operations/{record.operation_id}", record, None, done)

    def save_blackboard(
        self, operation_id: str, execution: int, values: Mapping[str, any_pb2.Any]
    ) -> None:
        save = BlackboardSave(operation_id, execution, values)
        self._writes.record(f"operations/{operation_id}", None, save, None)

    def submit(
        self, method: Callable[Concatenate[Any, P], R], *args: P.args, **kwargs: P.kwargs
    ) -> asyncio.Future[R]:
        """Any other write (`method` a Store method, e.g. Store.delete_operation) in order
        with the rest; its result or error comes in the future. By name: the writer
        process calls its own store's."""
        if kwargs:
            raise TypeError("store calls through the writer take positional arguments only")
        future: asyncio.Future[R] = self._loop.create_future()
        self._writes.call(method.__name__, args, functools.partial(_settle, future))
        return future

    def call(
        self, method: Callable[Concatenate[Any, P], object], *args: P.args, **kwargs: P.kwargs
    ) -> None:
        """`submit`, when nothing waits for the result: a failure is logged."""
        self.submit(method, *args, **kwargs).add_done_callback(_logged)

    def after(self, call: Callable[[], object]) -> None:
        """Call `call` on the loop once every job queued so far is done."""
        self._writes.barrier(call)

    async def drain(self) -> None:
        """Wait until every job queued so far is done."""
        done = asyncio.Event()
        self.after(done.set)
        await done.wait()

    async def close(self) -> None:
        await self.drain()
        await self._writes.close()
        self.store.close()


def _process_writer(store: Store) -> str | None:
    """The file a writer process may open for `store`'s writes, if the store allows one."""
    allows: Callable[[], str | None] | None = getattr(store, "process_writer", None)
    return allows() if allows is not None else None

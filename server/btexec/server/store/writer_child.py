"""The record writer process: `python -m btexec.server.store.writer_child PATH PARENT_PID`.

Started by writer_process.WriterProcess for an executive whose record is the SQLite file
PATH, which that executive has already opened, locked, checked and migrated. It reads
jobs from stdin, runs them through the same WriteRunner the writer thread ran (groups in
one transaction, the same order, the same failures), and answers on stdout; the wire is
described in writer_process.py. One thread: it takes the jobs that have arrived when it
is ready for them, so a group holds whatever came while the last one was written.

It dies with its executive (PR_SET_PDEATHSIG), so nothing is committed after the
executive is gone, and ends after the last job when its stdin closes.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import queue
import select
import signal
import sys
from collections.abc import Callable
from typing import Any

from btexec.server.events import EventRecord
from btexec.server.store import writer
from btexec.server.store.writer_process import (
    BARRIER,
    CALL,
    COMMIT,
    PIPE_BYTES,
    RECORD,
    Trees,
    frame,
    frames,
    widen,
)

log = logging.getLogger("btexec.record_writer")

PR_SET_PDEATHSIG = 1
_event = EventRecord._make


def _die_with(parent: int) -> None:
    """SIGKILL when the executive ends, however it ends (Linux); if it already has, exit."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:
        sys.exit(0)


class _Reply:
    """A job's callback, as the writer tells it: a 'done' reply with its arguments."""

    __slots__ = ("ident",)

    def __init__(self, ident: int) -> None:
        self.ident = ident

    def __call__(self, *args: Any) -> tuple[Any, ...]:
        return "d", self.ident, args


class _Dropped(_Reply):
    __slots__ = ()

    def __call__(self, *args: Any) -> tuple[Any, ...]:
        return "n", self.ident


class _Settled(_Reply):
    __slots__ = ()

    def __call__(self, *args: Any) -> tuple[Any, ...]:
        result, error = args
        return "x", self.ident, result, None if error is None else str(error)


def _failure(operation: str, error: Exception) -> tuple[Any, ...]:
    """The runner's on_error, as the writer tells it."""
    return "e", operation, str(error)


class Outbox:
    """What the runner tells, kept until `flush` sends it in one frame."""

    def __init__(self, fd: int) -> None:
        self._fd = fd
        self._replies: list[tuple[Any, ...]] = []

    def tell(self, call: Callable[..., Any], *args: Any) -> None:
        if call is writer._report_all:
            self._replies.extend(done(*arguments) for done, arguments in args[0])
        else:
            self._replies.append(call(*args))

    def ready(self) -> None:
        self._replies.append(("ready",))
        self.flush()

    def flush(self) -> None:
        if not self._replies:
            return
        data, self._replies = memoryview(frame(self._replies)), []
        while data:
            data = data[os.write(self._fd, data) :]


class PipeJobs:
    """The runner's JobQueue: jobs decoded from the pipe as they arrive. Whatever the
    runner told is sent before it looks for more (it has finished a group or a job)."""

    def __init__(self, fd: int, runner: writer.WriteRunner, outbox: Outbox) -> None:
        self._fd, self._runner, self._outbox = fd, runner, outbox
        self._buffer = bytearray()
        self._jobs: list[Callable[[], None]] = []
        self._next = 0
        self._ended = False
        self._trees = Trees()
        os.set_blocking(fd, False)

    def get(self) -> Callable[[], None] | None:
        self._outbox.flush()
        while self._next == len(self._jobs) and not self._ended:
            select.select([self._fd], [], [])
            self._read()
        return self._take()

    def get_nowait(self) -> Callable[[], None] | None:
        self._outbox.flush()
        if self._next == len(self._jobs) and not self._ended:
            self._read()
            if self._next == len(self._jobs) and not self._ended:
                raise queue.Empty
        return self._take()

    def _take(self) -> Callable[[], None] | None:
        if self._next == len(self._jobs):
            return None  # the executive closed the pipe: the end
        job = self._jobs[self._next]
        self._next += 1
        if self._next == len(self._jobs):
            self._jobs, self._next = [], 0
        return job

    def _read(self) -> None:
        try:
            data = os.read(self._fd, PIPE_BYTES)
        except BlockingIOError:
            return
        if not data:
            self._ended = True
            return
        self._buffer += data
        for jobs in frames(self._buffer):
            self._jobs.extend(self._decode(job) for job in jobs)

    def _decode(self, job: tuple[Any, ...]) -> Callable[[], None]:
        runner, kind = self._runner, job[0]
        if kind == COMMIT:
            _, ident, events, row = job
            batch = [_event(fields) for fields in events]
            return writer._Commit(
                runner, batch, _Reply(ident), self._trees.decode(row), _Dropped(ident)
            )
        if kind == RECORD:
            _, ident, operation, created, blackboard = job
            created_row = self._trees.decode(created)
            return writer._RecordWrite(runner, operation, created_row, blackboard, _Reply(ident))
        if kind == BARRIER:
            return writer._Barrier(runner._tell, _Reply(job[1]))
        if kind == CALL:
            _, ident, method, args = job
            self._trees.called(method, args)
            return writer._StoreCall(runner, method, args, _Settled(ident))
        operation = job[1]  # "r": resume
        return writer._OperationJob(operation, lambda: runner.resume(operation))


def main(argv: list[str]) -> int:
    path, parent = argv[1], int(argv[2])
    _die_with(parent)
    logging.basicConfig(
        level=logging.WARNING, format="record writer %(process)d: %(levelname)s %(message)s"
    )
    replies = os.dup(1)
    os.dup2(2, 1)  # nothing printed by mistake can reach the executive's pipe
    widen(replies)
    from btexec.server.store.sqlite import SqliteStore

    try:
        store = SqliteStore(path, prepared=True)
    except Exception as error:
        log.error("cannot open the record %s: %s", path, error)
        return 1
    outbox = Outbox(replies)
    outbox.ready()
    runner = writer.WriteRunner(store, outbox.tell, _failure)
    try:
        runner.work(PipeJobs(0, runner, outbox))
        outbox.flush()
    finally:
        store.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))

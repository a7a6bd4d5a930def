"""An SQLite record's writes in a process of their own, fed by the event loop over a pipe.

Why. Under load the writer thread took ~4x its CPU time in wall time: every statement
lets the GIL go while SQLite works and must then win it back from an event loop that
holds it ~92% of the time and gives it up only at its 5 ms switch interval. Events
waited for the record most of their latency (30 x 1: p50 41 of 48 ms, instrumented
bench/load.py). Here no thread of the executive waits for the GIL: the loop pickles the
jobs queued during one of its turns and writes them to the pipe without blocking, and
reads the replies when the pipe is readable. The writer process (writer_child.py) runs
the same WriteRunner as the thread did, with its own GIL, on the other core.

What stays the same: every job in order, groups of batches in one transaction, a
batch's `done` told only once it is committed, a failure reported to `on_error` for
its operation, that operation's later batches dropped until `resume`.

If the writer process ends unexpectedly, the writes it had not answered are reported
failed (their operations fail, as after any write error), and a new one takes the
next writes. If it cannot open the record at all, every write fails with that reason.
The process is killed with the executive (PR_SET_PDEATHSIG): a killed executive leaves
no writer behind that could still commit while the next one starts on the file.

Wire: frames of a 4-byte little-endian length and a pickle of a list.
Executive to writer:
    ("c", id, events, row)                  a batch (plain tuples) and its state's row, or None
    ("w", id, operation, created, board)    a created row or a blackboard
    ("r", operation)                        resume
    ("b", id)                               a barrier (StoreWriter.after)
    ("x", id, method, args)                 a Store method, by name
Writer to executive:
    ("ready",)                              the record is open
    ("d", id, args)                         done: call the job's callback with args
    ("n", id)                               a batch not written (its failure is an "e")
    ("e", operation, message)               a write of this operation failed
    ("x", id, result, message)              a store call's result, or its error message
A row travels without its tree when that is the tree last sent for its operation (Trees):
the executive passes the same tree object until a run ends, and a 10,000-node tree is
~400 KB.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import dataclasses
import fcntl
import itertools
import logging
import os
import pickle
import subprocess
import sys
from collections.abc import Callable
from typing import Any

from btexec.server.events import EventRecord
from btexec.server.store.base import BlackboardSave, OperationRecord
from btexec.server.store.errors import StoreError
from btexec.server.store.sql_rows import TERMINAL
from btexec.v1 import behavior_tree_pb2

log = logging.getLogger(__name__)

ErrorHandler = Callable[[str, Exception], object]

PIPE_BYTES = 1 << 20
"""Each pipe's buffer (F_SETPIPE_SZ; Linux's default limit for a user): a group of a
few hundred batches fits, so neither side waits on the other's reading."""

COMMAND = (sys.executable, "-m", "btexec.server.store.writer_child")
"""The writer process, started with the file and this process's id after it."""

_ROW_FIELDS = tuple(
    field.name for field in dataclasses.fields(OperationRecord) if field.name != "tree"
)

COMMIT, RECORD, BARRIER, CALL = "c", "w", "b", "x"

EncodedRow = tuple[dict[str, Any], behavior_tree_pb2.BehaviorTree | None]


class Trees:
    """The tree last sent for each operation, on both ends of the pipe: a row whose tree
    is that one travels without it. Both ends apply the same rule to the same rows in the
    same order (a run's end, or a delete, forgets), so they agree."""

    def __init__(self) -> None:
        self._last: dict[str, behavior_tree_pb2.BehaviorTree] = {}

    def encode(self, record: OperationRecord | None) -> EncodedRow | None:
        if record is None:
            return None
        ident, tree = record.operation_id, record.tree
        same = self._last.get(ident) is tree
        self._keep(ident, record.state, tree)
        return {name: getattr(record, name) for name in _ROW_FIELDS}, None if same else tree

    def decode(self, encoded: EncodedRow | None) -> OperationRecord | None:
        if encoded is None:
            return None
        values, tree = encoded
        ident = values["operation_id"]
        if tree is None:
            tree = self._last[ident]
        record = OperationRecord(tree=tree, **values)
        self._keep(ident, record.state, tree)
        return record

    def called(self, method: str, args: tuple[Any, ...]) -> None:
        """A store call passing through: a deleted operation's next row carries its tree."""
        if method == "delete_operation":
            self._last.pop(args[0], None)

    def clear(self) -> None:
        self._last.clear()

    def _keep(self, ident: str, state: int, tree: behavior_tree_pb2.BehaviorTree) -> None:
        if state in TERMINAL:
            self._last.pop(ident, None)  # the next run's rows start afresh
        else:
            self._last[ident] = tree


def frame(items: list[tuple[Any, ...]]) -> bytes:
    data = pickle.dumps(items, protocol=pickle.HIGHEST_PROTOCOL)
    return len(data).to_bytes(4, "little") + data


def frames(buffer: bytearray) -> list[list[tuple[Any, ...]]]:
    """The whole frames at the start of `buffer`, taken out of it."""
    found = []
    start = 0
    while len(buffer) - start >= 4:
        size = int.from_bytes(buffer[start : start + 4], "little")
        if len(buffer) - start - 4 < size:
            break
        found.append(pickle.loads(buffer[start + 4 : start + 4 + size]))
        start += 4 + size
    del buffer[:start]
    return found


def widen(fd: int) -> None:
    """The pipe's buffer to PIPE_BYTES, where the system allows it."""
    with contextlib.suppress(OSError, AttributeError):
        fcntl.fcntl(fd, fcntl.F_SETPIPE_SZ, PIPE_BYTES)


_Pending = tuple[str, str, Callable[..., object] | None]
"""A job sent and not yet answered: its kind, its operation ('' if none), its callback."""


class WriterProcess:
    """The executive's end of the pipe (StoreWriter's `_writes`); everything on the loop."""

    def __init__(
        self, path: str, on_error: ErrorHandler | None, loop: asyncio.AbstractEventLoop
    ) -> None:
        self._path = path
        self._on_error = on_error
        self._loop = loop
        self._queued: list[tuple[Any, ...]] = []  # jobs of this loop turn, not yet sent
        self._pending: dict[int, _Pending] = {}
        self._ids = itertools.count(1)
        self._trees = Trees()
        self._broken: StoreError | None = None  # set when no writer process can start
        self._closing = False
        self._closed: asyncio.Future[None] = loop.create_future()
        self._start()

    # -- the process ---------------------------------------------------------------------

    def _start(self) -> None:
        self._ready = False
        self._out: collections.deque[memoryview] = collections.deque()
        self._in = bytearray()
        self._sending = False
        self._process = process = subprocess.Popen(
            [*COMMAND, self._path, str(os.getpid())],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            close_fds=True,
        )
        assert process.stdin is not None and process.stdout is not None
        self._to, self._from = process.stdin.fileno(), process.stdout.fileno()
        for fd in (self._to, self._from):
            os.set_blocking(fd, False)
            widen(fd)
        self._loop.add_reader(self._from, self._readable)

    def _ended(self) -> None:
        """The writer process closed its end of the pipe, which it does only by exiting:
        at close, as asked; else it died, and what it had not answered is lost."""
        self._loop.remove_reader(self._from)
        if self._sending:
            self._loop.remove_writer(self._to)
            self._sending = False
        process = self._process
        for pipe in (process.stdin, process.stdout):
            if pipe is not None:
                with contextlib.suppress(OSError):
                    pipe.close()
        try:
            code = process.wait(timeout=5)  # its pipe is closed: it is exiting
        except subprocess.TimeoutExpired:
            process.kill()
            code = process.wait()
        lost, self._pending = self._pending, {}
        if lost or not self._closing:
            if self._ready:
                error = StoreError(
                    f"the record writer process for {self._path} ended unexpectedly (exit "
                    f"code {code}) before answering this write"
                )
            else:
                error = StoreError(
                    f"the record writer process for {self._path} could not start (exit "
                    f"code {code}); see the executive's log for why"
                )
            log.error("%s", error)
            if self._ready and not self._closing:
                self._trees.clear()
                self._start()  # the next writes go to a new one
            elif not self._closing:
                self._broken = error  # it would fail again: every write fails with this
            self._fail([lost[ident] for ident in sorted(lost)], error)
        if self._closing:
            if not self._closed.done():
                self._closed.set_result(None)
        elif self._queued:
            self._flush()

    # -- sending -------------------------------------------------------------------------

    def _queue(self, job: tuple[Any, ...]) -> None:
        if not self._queued:
            self._loop.call_soon(self._flush)
        self._queued.append(job)

    def _flush(self) -> None:
        """The jobs queued during the loop's turn, in one frame."""
        queued, self._queued = self._queued, []
        if not queued:
            return
        if self._broken is not None:
            self._fail([self._register(job) for job in queued if job[0] != "r"], self._broken)
            return
        self._out.append(memoryview(frame([self._encode(job) for job in queued])))
        self._send()

    def _register(self, job: tuple[Any, ...]) -> _Pending:
        kind = job[0]
        if kind == COMMIT:
            return kind, job[1][0].operation, job[3]
        if kind == RECORD:
            return kind, job[1], job[4]
        if kind == BARRIER:
            return kind, "", job[1]
        return kind, "", job[3]  # CALL; a resume is never registered

    def _encode(self, job: tuple[Any, ...]) -> tuple[Any, ...]:
        kind = job[0]
        if kind == "r":
            return job
        ident = next(self._ids)
        self._pending[ident] = self._register(job)
        if kind == COMMIT:  # events as plain tuples: a third of the pickling time
            return COMMIT, ident, [tuple(event) for event in job[1]], self._trees.encode(job[2])
        if kind == RECORD:
            return RECORD, ident, job[1], self._trees.encode(job[2]), job[3]
        if kind == BARRIER:
            return BARRIER, ident
        method, args = job[1], job[2]
        self._trees.called(method, args)
        return CALL, ident, method, args

    def _send(self) -> None:
        out = self._out
        while out:
            try:
                written = os.write(self._to, out[0])
            except BlockingIOError:
                break
            except OSError:  # it died: its replies' end tells (_ended)
                out.clear()
                break
            if written == len(out[0]):
                out.popleft()
            else:
                out[0] = out[0][written:]
        if out and not self._sending:
            self._loop.add_writer(self._to, self._send)
            self._sending = True
        elif not out and self._sending:
            self._loop.remove_writer(self._to)
            self._sending = False
        if not out and self._closing and self._process.stdin is not None:
            with contextlib.suppress(OSError):
                self._process.stdin.close()  # end of jobs: the writer finishes and exits

    # -- replies -------------------------------------------------------------------------

    def _readable(self) -> None:
        try:
            data = os.read(self._from, PIPE_BYTES)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._ended()
            return
        self._in += data
        for replies in frames(self._in):
            for reply in replies:
                try:
                    self._answer(reply)
                except Exception as error:  # as the loop would for a callback of its own
                    self._loop.call_exception_handler(
                        {
                            "message": f"store writer callback for {reply!r} failed",
                            "exception": error,
                        }
                    )

    def _answer(self, reply: tuple[Any, ...]) -> None:
        kind = reply[0]
        if kind == "d":
            callback = self._pending.pop(reply[1])[2]
            if callback is not None:
                callback(*reply[2])
        elif kind == "n":
            del self._pending[reply[1]]
        elif kind == "e":
            if self._on_error is not None:
                self._on_error(reply[1], StoreError(reply[2]))
        elif kind == "x":
            settle = self._pending.pop(reply[1])[2]
            assert settle is not None
            settle(reply[2], None if reply[3] is None else StoreError(reply[3]))
        elif kind == "ready":
            self._ready = True

    def _fail(self, jobs: list[_Pending], error: StoreError) -> None:
        """Jobs that will never be answered: their operations are told the write failed
        (once each), barriers pass, store calls raise."""
        told: set[str] = set()
        for kind, operation, callback in jobs:
            try:
                if kind in (COMMIT, RECORD):
                    if operation not in told and self._on_error is not None:
                        told.add(operation)
                        self._on_error(operation, error)
                    if kind == RECORD and callback is not None:
                        callback()
                elif kind == BARRIER:
                    assert callback is not None
                    callback()
                elif callback is not None:
                    callback(None, error)
            except Exception as failed:
                self._loop.call_exception_handler(
                    {"message": "store writer callback failed", "exception": failed}
                )

    # -- StoreWriter's _Writes -------------------------------------------------------------

    def commit(
        self, batch: list[EventRecord], done: Callable[[int], None], row: OperationRecord | None
    ) -> None:
        self._queue((COMMIT, batch, row, done))

    def record(
        self,
        operation: str,
        created: OperationRecord | None,
        blackboard: BlackboardSave | None,
        done: Callable[[], None] | None,
    ) -> None:
        self._queue((RECORD, operation, created, blackboard, done))

    def resume(self, operation: str) -> None:
        self._queue(("r", operation))

    def call(
        self, method: str, args: tuple[Any, ...], settle: Callable[[Any, Exception | None], None]
    ) -> None:
        self._queue((CALL, method, args, settle))

    def barrier(self, call: Callable[[], object]) -> None:
        self._queue((BARRIER, call))

    async def close(self) -> None:
        """Every job sent, then the end of the pipe: the writer commits what it has,
        answers, closes its connection and exits."""
        self._flush()
        self._closing = True
        if self._broken is None:
            self._send()
            await asyncio.shield(self._closed)

"""The executive's side of ExecuteSkillCalls: every call to one skill server on one stream.

A unary ExecuteSkill sets up a call object, an HTTP/2 stream and their completions on
both sides for every Task; under load that set-up was most of the skill-call path
(bench/task_overhead.py, bench/parallel_skills.py). Here each server has one long-lived
stream: a call is an entry in a message, and the calls made while the previous message
was being written (a Parallel's children, the Tasks of concurrent operations) travel
in the next one together.

The semantics are ExecuteSkill's, call by call: the outcome carries the status the
unary call would have ended with (skill_failures.failure turns it into the Task's
failure); a timeout cancels the call on the server, and so does cancelling the awaiting
task. When the stream breaks (the server died, restarted, stopped) the calls in flight
on it fail as a unary call would (UNAVAILABLE), and the next call opens a new stream.
A skill server without the method (UNIMPLEMENTED) is remembered and called unary.
When the token the executive presents changes (SIGHUP), new calls go on a new stream
and the old one ends once its calls have.
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

import grpc
from btexec.server.security.dialing import skill_metadata
from btexec.v1 import skill_pb2, skill_pb2_grpc

MAX_REQUEST_BYTES = 1 << 20
"""Calls sent together are split past this size (a larger call goes alone), keeping each
message well under a skill server's 4 MB receive limit, as a unary call would be."""


_LOST = {grpc.StatusCode.CANCELLED, grpc.StatusCode.INTERNAL, grpc.StatusCode.UNKNOWN}
"""How a stream ends when its server dies or stops mid-stream (not cancelled by the
executive, which never looks at a stream it closed): to a Task, the server is unreachable,
as a unary call to it would have found."""


class StreamUnsupported(Exception):
    """The skill server has no ExecuteSkillCalls: call it with ExecuteSkill."""


class StreamBroken(Exception):
    """The stream ended before the call did, with this status."""

    def __init__(self, code: grpc.StatusCode, details: str) -> None:
        super().__init__(f"{code.name}: {details}")
        self.code = code
        self.details = details


class CallTimedOut(Exception):
    """The call's timeout passed; it was cancelled on the skill server."""


class _Stream:
    """One ExecuteSkillCalls call and the skill calls in flight on it."""

    def __init__(self, stub: skill_pb2_grpc.SkillServiceStub, metadata: Any) -> None:
        self.metadata = metadata  # what it was opened with (skill_metadata() at the time)
        open_stream: Any = stub.ExecuteSkillCalls  # no request iterator: written with write()
        self._call: Any = open_stream(metadata=metadata)
        self._pending: dict[int, asyncio.Future[skill_pb2.SkillCallOutcome]] = {}
        self._starts: list[skill_pb2.SkillCall] = []
        self._cancels: list[int] = []
        self._wake = asyncio.Event()
        self.broken = False
        self.retired = False
        self._writer = asyncio.create_task(self._write())
        self._reader = asyncio.create_task(self._read())

    def submit(self, call: skill_pb2.SkillCall) -> asyncio.Future[skill_pb2.SkillCallOutcome]:
        future: asyncio.Future[skill_pb2.SkillCallOutcome] = (
            asyncio.get_running_loop().create_future()
        )
        self._pending[call.call_id] = future
        self._starts.append(call)
        self._wake.set()
        return future

    def cancel(self, call_id: int) -> None:
        """Tells the server to cancel the call (its outcome, when it comes, is dropped)."""
        if self._pending.pop(call_id, None) is not None and not self.broken:
            self._cancels.append(call_id)
            self._wake.set()

    def retire(self) -> None:
        """No new calls: the stream closes its side once the calls on it have ended."""
        self.retired = True
        self._wake.set()

    async def _write(self) -> None:
        call = self._call
        with contextlib.suppress(grpc.aio.AioRpcError, asyncio.InvalidStateError):
            while not self.broken:
                if not self._starts and not self._cancels:
                    if self.retired and not self._pending:
                        await call.done_writing()
                        return
                    self._wake.clear()
                    await self._wake.wait()
                    continue
                starts, self._starts = self._starts, []
                cancels, self._cancels = self._cancels, []
                for request in _requests(starts, cancels):
                    await call.write(request)

    async def _read(self) -> None:
        pending = self._pending
        failure: Exception
        try:
            async for response in self._call:
                for outcome in response.outcomes:
                    future = pending.pop(outcome.call_id, None)
                    if future is not None and not future.done():
                        future.set_result(outcome)
            failure = StreamBroken(
                grpc.StatusCode.UNAVAILABLE, "the skill server ended the call stream"
            )
        except grpc.aio.AioRpcError as error:
            code, details = error.code(), error.details() or ""
            if code == grpc.StatusCode.UNIMPLEMENTED:
                failure = StreamUnsupported(details)
            else:
                if code in _LOST:  # the server or the connection went away
                    code = grpc.StatusCode.UNAVAILABLE
                failure = StreamBroken(code, details)
        except asyncio.CancelledError:
            failure = StreamBroken(grpc.StatusCode.UNAVAILABLE, "the executive is stopping")
        self._fail(failure)

    def _fail(self, failure: Exception) -> None:
        self.broken = True
        self._wake.set()
        pending, self._pending = self._pending, {}
        for future in pending.values():
            if not future.done():
                future.set_exception(failure)

    async def close(self) -> None:
        self._call.cancel()
        for task in (self._writer, self._reader):
            task.cancel()
        await asyncio.gather(self._writer, self._reader, return_exceptions=True)
        self._fail(StreamBroken(grpc.StatusCode.UNAVAILABLE, "the executive is stopping"))


def _requests(
    starts: list[skill_pb2.SkillCall], cancels: list[int]
) -> list[skill_pb2.ExecuteSkillCallsRequest]:
    """The messages carrying these calls and cancellations: one, unless the calls together
    pass MAX_REQUEST_BYTES. The one message is built and measured whole (one copy of each
    call, one ByteSize in C): measuring and appending call by call cost 3x as much, 0.4 ms
    for a Parallel's 100 calls, on the event loop before the skill server had any."""
    request = skill_pb2.ExecuteSkillCallsRequest(calls=starts, cancel=cancels)
    if len(starts) <= 1 or request.ByteSize() <= MAX_REQUEST_BYTES:
        return [request]
    requests = [skill_pb2.ExecuteSkillCallsRequest(cancel=cancels)]
    size = 0
    for call in starts:
        call_size = call.ByteSize()
        if requests[-1].calls and size + call_size > MAX_REQUEST_BYTES:
            requests.append(skill_pb2.ExecuteSkillCallsRequest())
            size = 0
        requests[-1].calls.append(call)
        size += call_size
    return requests


class SkillCalls:
    """The calls to one skill server: on its current stream, opened when first needed."""

    def __init__(self, stub: skill_pb2_grpc.SkillServiceStub) -> None:
        self._stub = stub
        self._stream: _Stream | None = None
        self._next_id = 1
        self.supported = True  # False once the server said UNIMPLEMENTED

    def _current(self) -> _Stream:
        metadata = skill_metadata()
        stream = self._stream
        if stream is None or stream.broken or stream.metadata is not metadata:
            if stream is not None and not stream.broken:
                stream.retire()  # the token changed: its calls finish there
            stream = self._stream = _Stream(self._stub, metadata)
        return stream

    async def call(
        self, call: skill_pb2.SkillCall, timeout: float | None
    ) -> skill_pb2.SkillCallOutcome:
        """The call's outcome (its request already filled in; its id is set here).
        StreamUnsupported (call it unary instead: it was not run), StreamBroken, or
        CallTimedOut; cancelling the awaiting task cancels the call on the server."""
        call_id = call.call_id = self._next_id
        self._next_id += 1
        stream = self._current()
        future = stream.submit(call)
        timer = None
        if timeout is not None:
            timer = asyncio.get_running_loop().call_later(
                timeout, _time_out, stream, call_id, future
            )
        try:
            return await future
        except StreamUnsupported:
            self.supported = False
            raise
        except asyncio.CancelledError:
            stream.cancel(call_id)
            raise
        finally:
            if timer is not None:
                timer.cancel()

    async def close(self) -> None:
        stream, self._stream = self._stream, None
        if stream is not None:
            await stream.close()


def _time_out(
    stream: _Stream, call_id: int, future: asyncio.Future[skill_pb2.SkillCallOutcome]
) -> None:
    if not future.done():
        stream.cancel(call_id)
        future.set_exception(CallTimedOut())

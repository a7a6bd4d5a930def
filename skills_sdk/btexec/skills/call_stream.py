"""The skill server's side of ExecuteSkillCalls: many skill calls on one stream.

A unary ExecuteSkill costs a new HTTP/2 stream, a call object and a completion per
call on both sides: in a 100-Task Parallel that set-up, not the skills, is most of the
work (bench/parallel_skills.py). On this stream each call is an entry of a message, its
outcome an entry of another, and whatever is ready together travels together.

Each call runs exactly as ExecuteSkill runs it (`execute`, the servicer's one call
path) in its own task: cancelling it (the caller's `cancel` entry, its deadline in
`context.deadline`, the stream ending) is what cancelling a unary call is to the skill.
A bad entry (call id 0, an id already running) gets its own INVALID_ARGUMENT outcome
and the stream goes on.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass

import grpc
from btexec.v1 import skill_pb2

MAX_RESPONSE_BYTES = 1 << 20
"""Outcomes sent together are split past this size (one larger outcome goes alone), so a
message of many results stays well under the caller's 4 MB receive limit."""


@dataclass(frozen=True)
class Refusal:
    """How a call ends when it does not return a result: a gRPC status code, its message,
    and with ABORTED the skill's own error."""

    code: grpc.StatusCode
    message: str
    skill_error: skill_pb2.SkillError | None = None


Execute = Callable[
    [skill_pb2.ExecuteSkillRequest, float | None],
    Awaitable[skill_pb2.ExecuteSkillResponse | Refusal],
]


class _Calls:
    """The calls running on one stream and the outcomes not yet sent."""

    def __init__(self, execute: Execute) -> None:
        self._execute = execute
        self._running: dict[int, asyncio.Task[None]] = {}
        self._expired: set[int] = set()
        self._timers: dict[int, asyncio.TimerHandle] = {}
        # The next message: each outcome is written in place there (no copy on sending).
        self._outbox = skill_pb2.ExecuteSkillCallsResponse()
        self._ready = asyncio.Event()
        self.reading = True
        self.reader_error: BaseException | None = None

    async def read(self, requests: AsyncIterator[skill_pb2.ExecuteSkillCallsRequest]) -> None:
        """Starts and cancels calls as the caller asks, until it closes its side."""
        try:
            async for request in requests:
                for call in request.calls:
                    self._start(call)
                for call_id in request.cancel:
                    task = self._running.get(call_id)
                    if task is not None:
                        task.cancel()
        except Exception as error:  # an undecodable request (RequestDecoding aborts)
            self.reader_error = error
        finally:
            self.reading = False
            self._ready.set()

    def _start(self, call: skill_pb2.SkillCall) -> None:
        call_id = call.call_id
        if call_id == 0 or call_id in self._running:
            why = "call_id 0" if call_id == 0 else f"call_id {call_id} is already running"
            outcome = self._outcome(call_id)
            outcome.code = grpc.StatusCode.INVALID_ARGUMENT.value[0]
            outcome.message = f"ExecuteSkillCalls: {why} (each call needs its own non-zero id)"
            return
        remaining: float | None = None
        if call.request.context.HasField("deadline"):
            remaining = call.request.context.deadline.ToNanoseconds() / 1e9 - time.time()
            loop = asyncio.get_running_loop()
            self._timers[call_id] = loop.call_later(max(remaining, 0.0), self._expire, call_id)
        self._running[call_id] = asyncio.create_task(self._run(call, remaining))

    def _expire(self, call_id: int) -> None:
        """The call's deadline passed: cancelled like a unary call past its deadline."""
        task = self._running.get(call_id)
        if task is not None:
            self._expired.add(call_id)
            task.cancel()

    async def _run(self, call: skill_pb2.SkillCall, remaining: float | None) -> None:
        call_id = call.call_id
        try:
            result = await self._execute(call.request, remaining)
        except asyncio.CancelledError:
            expired = call_id in self._expired
            code = grpc.StatusCode.DEADLINE_EXCEEDED if expired else grpc.StatusCode.CANCELLED
            outcome = self._outcome(call_id)
            outcome.code = code.value[0]
            outcome.message = "Deadline Exceeded" if expired else "cancelled by the caller"
        else:
            outcome = self._outcome(call_id)
            if isinstance(result, Refusal):
                outcome.code = result.code.value[0]
                outcome.message = result.message
                if result.skill_error is not None:
                    outcome.skill_error.CopyFrom(result.skill_error)
            else:
                outcome.response.CopyFrom(result)
        finally:
            self._running.pop(call_id, None)
            self._expired.discard(call_id)
            timer = self._timers.pop(call_id, None)
            if timer is not None:
                timer.cancel()

    def _outcome(self, call_id: int) -> skill_pb2.SkillCallOutcome:
        """The call's outcome, to fill in: an entry of the next message already."""
        self._ready.set()
        return self._outbox.outcomes.add(call_id=call_id)

    async def responses(self) -> AsyncIterator[skill_pb2.ExecuteSkillCallsResponse]:
        """What ended since the last message, until the caller has closed its side and
        every call it started has ended."""
        while True:
            if self._outbox.outcomes:
                batch, self._outbox = self._outbox, skill_pb2.ExecuteSkillCallsResponse()
                for response in _responses(batch):
                    yield response
                continue
            if not self.reading and not self._running:
                return
            self._ready.clear()
            await self._ready.wait()

    def cancel_all(self) -> None:
        for task in self._running.values():
            task.cancel()


def _responses(
    batch: skill_pb2.ExecuteSkillCallsResponse,
) -> list[skill_pb2.ExecuteSkillCallsResponse]:
    """`batch` as it is, unless its outcomes together pass MAX_RESPONSE_BYTES: then runs of
    at most that size (each at least one outcome). Measured whole (one ByteSize in C), not
    outcome by outcome, and sent without copying: for 100 outcomes the copies and sizes
    were most of the time between the skills' ends and the message leaving."""
    if len(batch.outcomes) <= 1 or batch.ByteSize() <= MAX_RESPONSE_BYTES:
        return [batch]
    parts = [skill_pb2.ExecuteSkillCallsResponse()]
    size = 0
    for outcome in batch.outcomes:
        bytes_ = outcome.ByteSize()
        if parts[-1].outcomes and size + bytes_ > MAX_RESPONSE_BYTES:
            parts.append(skill_pb2.ExecuteSkillCallsResponse())
            size = 0
        parts[-1].outcomes.append(outcome)
        size += bytes_
    return parts


async def serve_calls(
    execute: Execute, requests: AsyncIterator[skill_pb2.ExecuteSkillCallsRequest]
) -> AsyncIterator[skill_pb2.ExecuteSkillCallsResponse]:
    """The ExecuteSkillCalls stream: its responses, while the calls run. However the stream
    ends (the caller closes or cancels it, the server stops), no call is left running."""
    calls = _Calls(execute)
    reader = asyncio.create_task(calls.read(requests))
    try:
        async for response in calls.responses():
            yield response
        await reader
        if calls.reader_error is not None:
            raise calls.reader_error
    finally:
        reader.cancel()
        calls.cancel_all()

"""The skill server's side of ExecuteSkillCalls: many skill calls on one stream.

A unary ExecuteSkill costs a new HTTP/2 stream, a call object and a completion per
call on both sides: in a 100-Task Parallel that set-up, not the skills, is most of the
work (bench/parallel_skills.py). On this stream each call is an entry of a message, its
outcome an entry of another, and whatever is ready together travels together.

Each call runs as ExecuteSkill runs it (SkillServicer.start: the same skill lookup,
parameters, context and skill task as `execute`), and cancelling it (the caller's `cancel`
entry, its deadline in `context.deadline`, the stream ending) is what cancelling a unary
call is to the skill.
A bad entry (call id 0, an id already running) gets its own INVALID_ARGUMENT outcome
and the stream goes on.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from functools import partial
from typing import Any, Protocol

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


class Running(Protocol):
    """A started call (btexec.skills.service.RunningCall)."""

    @property
    def ended(self) -> asyncio.Future[Any]:
        """Done when the skill is."""
        ...

    def outcome(self) -> skill_pb2.ExecuteSkillResponse | Refusal:
        """Once `ended` is done: the response, or the status the call ends with."""
        ...

    def cancel(self) -> None:
        """The caller gave up: cancels the skill as a cancelled ExecuteSkill's is."""
        ...


Start = Callable[[skill_pb2.ExecuteSkillRequest, float | None], "Running | Refusal"]
"""Starts one call (SkillServicer.start): it runs, or it ends at once with a status."""


class _Calls:
    """The calls running on one stream and the outcomes not yet sent. A call is its skill's
    task alone: its end is handed over by a callback on the skill's future, not by a task
    awaiting it (a task, its steps and a loop pass per call: a third of the server's work
    on a 100-call message, in the start and end that bound a Parallel's wall time)."""

    def __init__(self, start: Start) -> None:
        self._begin = start
        self._running: dict[int, Running] = {}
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
                    self._stop(call_id, grpc.StatusCode.CANCELLED, "cancelled by the caller")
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
        running = self._begin(call.request, remaining)
        if isinstance(running, Refusal):
            self._refused(self._outcome(call_id), running)
            return
        self._running[call_id] = running
        running.ended.add_done_callback(partial(self._ended, call_id, running))
        if remaining is not None:
            loop = asyncio.get_running_loop()
            self._timers[call_id] = loop.call_later(
                max(remaining, 0.0),
                self._stop,
                call_id,
                grpc.StatusCode.DEADLINE_EXCEEDED,
                "Deadline Exceeded",
            )

    def _stop(self, call_id: int, code: grpc.StatusCode, message: str) -> None:
        """The caller cancelled the call, or its deadline passed: the skill is cancelled
        and the call ends with `code` now, as a unary call would."""
        running = self._running.pop(call_id, None)
        if running is None:
            return
        self._forget_timer(call_id)
        running.cancel()
        outcome = self._outcome(call_id)
        outcome.code = code.value[0]
        outcome.message = message

    def _ended(self, call_id: int, running: Running, ended: asyncio.Future[Any]) -> None:
        if self._running.get(call_id) is not running:
            return  # stopped already (its outcome sent), or the stream has ended
        del self._running[call_id]
        self._forget_timer(call_id)
        result = running.outcome()
        outcome = self._outcome(call_id)
        if isinstance(result, Refusal):
            self._refused(outcome, result)
        else:
            outcome.response.CopyFrom(result)

    def _forget_timer(self, call_id: int) -> None:
        timer = self._timers.pop(call_id, None)
        if timer is not None:
            timer.cancel()

    @staticmethod
    def _refused(outcome: skill_pb2.SkillCallOutcome, refusal: Refusal) -> None:
        outcome.code = refusal.code.value[0]
        outcome.message = refusal.message
        if refusal.skill_error is not None:
            outcome.skill_error.CopyFrom(refusal.skill_error)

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
        """The stream has ended: every call still running is cancelled (no outcome)."""
        running, self._running = self._running, {}
        for call_id, call in running.items():
            self._forget_timer(call_id)
            call.cancel()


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
    start: Start, requests: AsyncIterator[skill_pb2.ExecuteSkillCallsRequest]
) -> AsyncIterator[skill_pb2.ExecuteSkillCallsResponse]:
    """The ExecuteSkillCalls stream: its responses, while the calls run. However the stream
    ends (the caller closes or cancels it, the server stops), no call is left running."""
    calls = _Calls(start)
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

"""ExecuteSkillCalls, spoken directly to a real skill server (examples/skills/basic.py):
each call on the stream means what ExecuteSkill means, bad entries are refused one by one,
and cancelling or timing out a call cancels its skill."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Iterator
from typing import Any

import grpc
import pytest
from btexec.examples.v1 import basic_pb2
from btexec.v1 import skill_pb2, skill_pb2_grpc
from google.protobuf import any_pb2, empty_pb2
from google.protobuf.message import Message

from tests.support.processes import ServerProcess, skill_server_argv, started

OK, NOT_FOUND = grpc.StatusCode.OK.value[0], grpc.StatusCode.NOT_FOUND.value[0]
INVALID = grpc.StatusCode.INVALID_ARGUMENT.value[0]


@pytest.fixture(scope="module")
def server() -> Iterator[ServerProcess]:
    with started(skill_server_argv()) as process:
        yield process


def request(skill_id: str, params: Message | None = None) -> skill_pb2.ExecuteSkillRequest:
    packed = any_pb2.Any()
    if params is not None:
        packed.Pack(params)
    return skill_pb2.ExecuteSkillRequest(skill_id=skill_id, parameters=packed)


class Stream:
    """One ExecuteSkillCalls stream and the outcomes it has received, by call id."""

    def __init__(self, channel: grpc.aio.Channel) -> None:
        self.call: Any = skill_pb2_grpc.SkillServiceStub(channel).ExecuteSkillCalls()
        self.outcomes: dict[int, skill_pb2.SkillCallOutcome] = {}
        self.messages: list[list[int]] = []

    async def send(
        self, *calls: tuple[int, skill_pb2.ExecuteSkillRequest], cancel: Any = ()
    ) -> None:
        await self.call.write(
            skill_pb2.ExecuteSkillCallsRequest(
                calls=[skill_pb2.SkillCall(call_id=i, request=r) for i, r in calls],
                cancel=list(cancel),
            )
        )

    async def until(self, *call_ids: int) -> dict[int, skill_pb2.SkillCallOutcome]:
        """Reads until every one of `call_ids` has its outcome."""
        while not set(call_ids) <= set(self.outcomes):
            response = await asyncio.wait_for(self.call.read(), 30)
            assert response is not grpc.aio.EOF, f"stream ended before {call_ids}"
            self.messages.append([o.call_id for o in response.outcomes])
            for outcome in response.outcomes:
                assert outcome.call_id not in self.outcomes, f"call {outcome.call_id} twice"
                self.outcomes[outcome.call_id] = outcome
        return self.outcomes


@pytest.fixture
async def stream(server: ServerProcess) -> AsyncIterator[Stream]:
    async with grpc.aio.insecure_channel(server.address) as channel:
        opened = Stream(channel)
        yield opened
        opened.call.cancel()


def unary(server: ServerProcess, req: skill_pb2.ExecuteSkillRequest) -> grpc.RpcError:
    """What ExecuteSkill answers for the same request (it must fail)."""
    with grpc.insecure_channel(server.address) as channel, pytest.raises(grpc.RpcError) as raised:
        skill_pb2_grpc.SkillServiceStub(channel).ExecuteSkill(req, timeout=30)
    return raised.value


async def test_calls_in_one_message_each_get_the_outcome_execute_skill_would_give(
    server: ServerProcess, stream: Stream
) -> None:
    echo = request("echo", basic_pb2.EchoParams(text="on the stream"))
    unknown = request("grasp")
    wrong = request("sleep", basic_pb2.EchoParams(text="x"))
    failing = request("fail", basic_pb2.FailParams(message="jammed", code=7))
    await stream.send((1, echo), (2, unknown), (3, wrong), (4, failing), (5, request("noop")))
    got = await stream.until(1, 2, 3, 4, 5)

    assert got[1].code == OK
    result = basic_pb2.EchoResult()
    assert got[1].response.result.Unpack(result) and result.text == "on the stream"
    assert got[5].code == OK and got[5].response.result.type_url.endswith("google.protobuf.Empty")
    for call_id, req in ((2, unknown), (3, wrong)):
        refused = unary(server, req)
        assert (got[call_id].code, got[call_id].message) == (
            refused.code().value[0],
            refused.details(),
        )
    assert got[2].code == NOT_FOUND and "this server has: " in got[2].message
    assert got[3].code == INVALID and "expects parameters of type" in got[3].message
    aborted = grpc.StatusCode.ABORTED.value[0]
    assert (got[4].code, got[4].skill_error.code, got[4].skill_error.message) == (
        aborted,
        7,
        "jammed",
    )
    assert not got[1].HasField("skill_error")


async def test_a_bad_call_id_is_refused_alone_and_the_stream_goes_on(stream: Stream) -> None:
    await stream.send((0, request("noop")))
    await stream.send((9, request("sleep", basic_pb2.SleepParams(seconds=30))))
    await stream.send((9, request("noop")), (10, request("noop")))
    got = await stream.until(0, 10)
    assert (got[0].code, got[0].message) == (
        INVALID,
        "ExecuteSkillCalls: call_id 0 (each call needs its own non-zero id)",
    )
    assert got[10].code == OK
    # The second 9 was refused while the first still runs: its refusal is call 9's outcome.
    assert got[9].code == INVALID and "call_id 9 is already running" in got[9].message
    await stream.send(cancel=[9])


async def test_cancelling_a_call_cancels_its_skill_and_leaves_the_others(stream: Stream) -> None:
    long = request("sleep", basic_pb2.SleepParams(seconds=60))
    await stream.send((1, long), (2, long))
    await stream.send(cancel=[1, 404])  # an unknown id is ignored
    got = await stream.until(1)
    assert (got[1].code, got[1].message) == (
        grpc.StatusCode.CANCELLED.value[0],
        "cancelled by the caller",
    )
    assert 2 not in got  # still sleeping
    await stream.send((3, request("noop")))
    assert (await stream.until(3))[3].code == OK
    await stream.send(cancel=[2])
    assert (await stream.until(2))[2].code == grpc.StatusCode.CANCELLED.value[0]


async def test_a_call_past_its_deadline_ends_deadline_exceeded(stream: Stream) -> None:
    long = request("sleep", basic_pb2.SleepParams(seconds=60))
    long.context.deadline.GetCurrentTime()
    long.context.deadline.FromNanoseconds(long.context.deadline.ToNanoseconds() + 200_000_000)
    await stream.send((1, long))
    got = await stream.until(1)
    assert got[1].code == grpc.StatusCode.DEADLINE_EXCEEDED.value[0]


async def test_closing_its_side_lets_running_calls_end_then_the_stream_ends(
    stream: Stream,
) -> None:
    await stream.send((1, request("sleep", basic_pb2.SleepParams(seconds=0.2))))
    await stream.call.done_writing()
    got = await stream.until(1)
    slept = basic_pb2.SleepResult()
    assert got[1].code == OK and got[1].response.result.Unpack(slept)
    assert await asyncio.wait_for(stream.call.read(), 30) is grpc.aio.EOF
    assert await stream.call.code() == grpc.StatusCode.OK


async def test_an_undecodable_message_ends_the_stream_invalid_argument(
    server: ServerProcess,
) -> None:
    async with grpc.aio.insecure_channel(server.address) as channel:
        raw = channel.stream_stream(
            "/btexec.v1.SkillService/ExecuteSkillCalls",
            request_serializer=lambda data: data,
            response_deserializer=lambda data: data,
        )
        call = raw()
        await call.write(b"\x0a\xff\xff")  # field 1 (calls), length past the end
        with pytest.raises(grpc.aio.AioRpcError) as refused:
            await asyncio.wait_for(call.read(), 30)
        assert refused.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert "ExecuteSkillCallsRequest" in (refused.value.details() or "")
    # The server still serves.
    async with grpc.aio.insecure_channel(server.address) as channel:
        again = Stream(channel)
        await again.send((1, request("noop")))
        assert (await again.until(1))[1].code == OK
        again.call.cancel()


async def test_calls_sent_together_are_answered_in_few_messages(stream: Stream) -> None:
    """Outcomes ready together travel together: 50 noop calls in one message come back in
    fewer messages than calls (the point of the stream; how few depends on timing)."""
    calls = [(i, request("noop", empty_pb2.Empty())) for i in range(1, 51)]
    await stream.send(*calls)
    got = await stream.until(*range(1, 51))
    assert all(outcome.code == OK for outcome in got.values())
    assert len(stream.messages) < 50

"""context.sleep (a future and a loop timer) and SkillRuns (the caller awaits a future the
skill's task fills, not the task under asyncio.shield): cancellation still reaches the skill
in order, promptly, and every way a call can end still reaches its caller.

In-process with the SDK's real objects (no mocks), plus a real basic.py server for a gRPC
deadline shorter than the sleep. A wait that only a cancellation can end stands for
"promptly": the test would hang (and its guard fail it) if the cancellation did not land.
"""

from __future__ import annotations

import asyncio
import uuid
from collections.abc import AsyncIterator

import grpc
import pytest
from btexec.examples.v1 import basic_pb2
from btexec.skills import SkillContext, SkillError, skill
from btexec.skills.context import Cancellation
from btexec.skills.running import Failed, Failure, SkillRuns
from btexec.v1 import skill_pb2, skill_pb2_grpc
from google.protobuf import any_pb2, empty_pb2

from tests.skills.conftest import CANCEL_SEEN_WITHIN, ONLY_CANCELLATION_ENDS, wait_for_output
from tests.support.processes import ServerProcess

GUARD = 30.0  # a hang guard for what is due at once, never a measurement


async def test_setting_cancelled_mid_sleep_raises_and_leaves_no_sleeper() -> None:
    context = SkillContext()
    assert isinstance(context.cancelled, Cancellation)
    sleeping = asyncio.ensure_future(context.sleep(ONLY_CANCELLATION_ENDS))
    await asyncio.sleep(0)
    assert not sleeping.done()
    context.cancelled.set()
    with pytest.raises(asyncio.CancelledError):
        await asyncio.wait_for(sleeping, GUARD)
    assert not context.cancelled._sleepers  # the woken sleep has left (and its timer gone)


async def test_cancelling_the_sleeping_task_ends_the_sleep_only() -> None:
    context = SkillContext()
    sleeping = asyncio.ensure_future(context.sleep(ONLY_CANCELLATION_ENDS))
    await asyncio.sleep(0)
    sleeping.cancel()
    with pytest.raises(asyncio.CancelledError):
        await asyncio.wait_for(sleeping, GUARD)
    assert sleeping.cancelled()
    assert not context.cancelled.is_set()  # the call itself was not cancelled
    assert not context.cancelled._sleepers
    await context.sleep(0)  # the context still sleeps


async def test_sleeps_end_on_their_timer_and_each_is_woken_by_one_cancellation() -> None:
    context = SkillContext()
    assert await context.sleep(0) is None
    assert await context.sleep(-1) is None  # a negative time is no time
    assert await context.sleep(float("nan")) is None  # nor is NaN (no timer out of order)
    assert await context.sleep(0.001) is None
    sleeps = [asyncio.ensure_future(context.sleep(ONLY_CANCELLATION_ENDS)) for _ in range(3)]
    await asyncio.sleep(0)
    context.cancelled.set()
    ended = await asyncio.wait_for(asyncio.gather(*sleeps, return_exceptions=True), GUARD)
    assert all(isinstance(error, asyncio.CancelledError) for error in ended)
    with pytest.raises(asyncio.CancelledError):
        await context.sleep(0)


async def test_a_context_given_a_plain_event_still_sleeps_and_is_cancelled() -> None:
    context = SkillContext(cancelled=asyncio.Event())
    await context.sleep(0)
    sleeping = asyncio.ensure_future(context.sleep(ONLY_CANCELLATION_ENDS))
    await asyncio.sleep(0)
    context.cancelled.set()
    with pytest.raises(asyncio.CancelledError):
        await asyncio.wait_for(sleeping, GUARD)


seen: dict[str, object] = {}


@skill
async def napping(params: empty_pb2.Empty, context: SkillContext) -> empty_pb2.Empty:
    """Sleeps until cancelled, noting whether `context.cancelled` was set first."""
    seen["started"] = True
    try:
        await context.sleep(ONLY_CANCELLATION_ENDS)
    except asyncio.CancelledError:
        seen["cancelled_first"] = context.cancelled.is_set()
        raise
    return empty_pb2.Empty()


@skill
async def raising(params: empty_pb2.Empty, context: SkillContext) -> empty_pb2.Empty:
    """Fails in each way a skill can, as `context.operation` says."""
    if context.operation == "skill-error":
        raise SkillError("jammed", code=7)
    if context.operation == "cancelled-itself":
        raise asyncio.CancelledError
    if context.operation == "wrong-type":
        return basic_pb2.SleepResult()  # type: ignore[return-value]
    raise RuntimeError("boom")


@pytest.fixture
async def runs() -> AsyncIterator[SkillRuns]:
    seen.clear()
    runs = SkillRuns()
    yield runs
    runs.cancel_all()
    await runs.wait_idle(GUARD)


async def test_a_cancelled_caller_sets_cancelled_before_the_skill_sees_cancellation(
    runs: SkillRuns,
) -> None:
    context = SkillContext()
    caller = asyncio.ensure_future(runs.run(napping, empty_pb2.Empty(), context))
    while "started" not in seen:
        await asyncio.sleep(0)
    caller.cancel()
    with pytest.raises(asyncio.CancelledError):
        await asyncio.wait_for(caller, GUARD)
    await runs.wait_idle(GUARD)
    assert seen["cancelled_first"] is True
    assert context.cancelled.is_set()


async def test_stopping_before_a_skill_first_runs_still_tells_its_caller(
    runs: SkillRuns,
) -> None:
    caller = asyncio.ensure_future(runs.run(napping, empty_pb2.Empty(), SkillContext()))
    # FIFO: the caller's first step (which schedules the skill's task), then cancel_all,
    # then the skill task's first step, which never enters the skill.
    asyncio.get_running_loop().call_soon(runs.cancel_all)
    outcome = await asyncio.wait_for(caller, GUARD)
    assert isinstance(outcome, Failed) and outcome.kind is Failure.STOPPING
    assert "started" not in seen
    await runs.wait_idle(GUARD)
    assert not runs._running


@pytest.mark.parametrize(
    ("operation", "expected"),
    [
        ("skill-error", SkillError("jammed", code=7)),
        ("cancelled-itself", Failed(Failure.BROKEN, "raised CancelledError without being")),
        ("wrong-type", Failed(Failure.BROKEN, "returned SleepResult, expected")),
        ("other", Failed(Failure.BROKEN, "skill 'raising' raised RuntimeError: boom")),
    ],
)
async def test_each_way_a_skill_fails_reaches_its_caller(
    runs: SkillRuns, operation: str, expected: SkillError | Failed
) -> None:
    outcome = await asyncio.wait_for(
        runs.run(raising, empty_pb2.Empty(), SkillContext(operation=operation)), GUARD
    )
    assert type(outcome) is type(expected)
    if isinstance(expected, SkillError):
        assert isinstance(outcome, SkillError)
        assert (outcome.code, outcome.message) == (7, "jammed")
    else:
        assert isinstance(outcome, Failed)
        assert outcome.kind is expected.kind and expected.message in outcome.message
    assert not runs._running


async def test_a_grpc_deadline_shorter_than_the_sleep_cancels_it(
    basic_server: ServerProcess,
) -> None:
    operation = f"operations/{uuid.uuid4()}"
    parameters = any_pb2.Any()
    parameters.Pack(basic_pb2.SleepParams(seconds=ONLY_CANCELLATION_ENDS))
    request = skill_pb2.ExecuteSkillRequest(
        skill_id="sleep",
        parameters=parameters,
        context=skill_pb2.SkillContext(operation=operation, node_id=5, node_name="short"),
    )
    async with grpc.aio.insecure_channel(basic_server.address) as channel:
        stub = skill_pb2_grpc.SkillServiceStub(channel)
        with pytest.raises(grpc.aio.AioRpcError) as raised:
            await stub.ExecuteSkill(request, timeout=0.5)
    assert raised.value.code() == grpc.StatusCode.DEADLINE_EXCEEDED
    await wait_for_output(
        basic_server,
        "skill 'sleep' stopped after cancellation: cancelled",
        operation,
        within=CANCEL_SEEN_WITHIN,
    )

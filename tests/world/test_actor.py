"""The WorldActor: one thread owns PyBullet; motions interleave with quick calls."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import pytest
from btexec.v1 import world_pb2 as pb
from btexec.world import ErrorKind, Scene, WorldActor, WorldError

from tests.world.conftest import pose

SLOW_MOVE = pb.MoveRobotRequest(pose=pose(0.3, 0.35, 0.8), speed=0.02, max_steps=200_000)


@pytest.fixture
async def actor() -> AsyncIterator[WorldActor]:
    actor = WorldActor(seed=0)
    await actor.start_async()
    yield actor
    await actor.close_async()


async def start_slow_move(actor: WorldActor) -> asyncio.Task[pb.MoveRobotResponse]:
    """A move that runs for many chunks; returns once it has stepped."""
    before = await actor.call(lambda s: s.step_count, "count")
    task = asyncio.ensure_future(actor.run_motion(lambda s: s.move(SLOW_MOVE), "slow move"))
    while await actor.call(lambda s: s.step_count, "count") == before:
        pass
    return task


async def test_calls_return_results_and_world_errors(actor: WorldActor) -> None:
    objects = await actor.call(lambda s: s.list_objects(), "list")
    assert [o.name for o in objects.objects] == ["red_cube", "green_cube", "blue_cube"]
    with pytest.raises(WorldError) as error:
        await actor.call(lambda s: s.get_object("nope"), "get")
    assert error.value.kind is ErrorKind.NOT_FOUND


async def test_quick_calls_are_served_while_a_motion_runs(actor: WorldActor) -> None:
    move = await start_slow_move(actor)
    first = await actor.call(lambda s: s.robot_state().end_effector, "state")
    io = await actor.call(lambda s: s.read_io(), "read I/O")
    assert len(io.inputs) == 8
    while True:  # the arm keeps moving between our calls, which are answered meanwhile
        second = await actor.call(lambda s: s.robot_state().end_effector, "state")
        assert not move.done()
        if (first.x, first.y, first.z) != (second.x, second.y, second.z):
            break
    move.cancel()
    with pytest.raises(asyncio.CancelledError):
        await move


async def test_a_second_motion_is_refused_while_one_runs() -> None:
    actor = WorldActor(busy_grace=0.0)
    await actor.start_async()
    try:
        move = await start_slow_move(actor)
        with pytest.raises(WorldError) as error:
            await actor.run_motion(lambda s: s.step(10), "step")
        assert error.value.kind is ErrorKind.FAILED_PRECONDITION
        assert "cannot step: the world is busy with slow move" in error.value.message
        move.cancel()
        with pytest.raises(asyncio.CancelledError):
            await move
    finally:
        await actor.close_async()


async def test_a_motion_arriving_during_another_waits_for_it_within_the_grace() -> None:
    actor = WorldActor(busy_grace=60.0)
    await actor.start_async()
    try:
        before = await actor.call(lambda s: s.step_count, "count")
        request = pb.MoveRobotRequest(pose=pose(0.5, 0, 0.9))
        first = asyncio.ensure_future(actor.run_motion(lambda s: s.move(request), "move"))
        await asyncio.sleep(0)  # let it queue its command first
        second = await actor.run_motion(lambda s: s.step(10), "step")
        # The step ran after the whole move, not interleaved with it.
        assert second.info.step_count == before + (await first).steps + 10
    finally:
        await actor.close_async()


async def test_cancelling_the_caller_stops_the_motion_and_frees_the_arm(actor: WorldActor) -> None:
    move = await start_slow_move(actor)
    move.cancel()
    with pytest.raises(asyncio.CancelledError):
        await move
    # The next motion is accepted, so the cancelled one has ended; the arm held still.
    stopped = await actor.call(lambda s: s.robot_state().end_effector, "state")
    await actor.run_motion(lambda s: s.step(240), "step")
    held = await actor.call(lambda s: s.robot_state().end_effector, "state")
    assert abs(held.x - stopped.x) + abs(held.y - stopped.y) + abs(held.z - stopped.z) < 0.005


async def test_reset_interrupts_a_running_motion(actor: WorldActor) -> None:
    move = await start_slow_move(actor)
    reset = await actor.call(lambda s: s.reset(4), "reset the world", resets=True)
    assert reset.info.seed == 4 and reset.info.step_count > 0
    with pytest.raises(WorldError) as error:
        await move
    assert error.value.kind is ErrorKind.ABORTED
    assert "slow move was interrupted by reset the world" in error.value.message


async def test_closing_fails_the_running_motion_and_later_calls(actor: WorldActor) -> None:
    move = await start_slow_move(actor)
    await actor.close_async()
    with pytest.raises(WorldError) as error:
        await move
    assert error.value.kind is ErrorKind.UNAVAILABLE
    with pytest.raises(WorldError) as error:
        await actor.call(lambda s: s.info(), "info")
    assert error.value.kind is ErrorKind.UNAVAILABLE


def test_sync_calls_and_a_seed(shared_scene: Scene) -> None:
    del shared_scene  # only to share the module's PyBullet start-up cost ordering
    actor = WorldActor(seed=9)
    actor.start()
    try:
        assert actor.call_sync(lambda s: s.info().seed, "info") == 9
        stepped = actor.run_motion_sync(lambda s: s.step(100), "step")
        assert stepped.info.step_count >= 100
        info = actor.call_sync(lambda s: s.info(), "info")
        assert info.busy_seconds >= info.physics_seconds > 0
    finally:
        actor.close()


def test_a_negative_realtime_factor_is_rejected() -> None:
    with pytest.raises(ValueError, match="realtime_factor"):
        WorldActor(realtime_factor=-1)

"""The world served in-process keeps the event loop free, and paces motions when asked.

The executive serves the world on its own asyncio loop with serve_world; a long move must not
stall that loop, or node-state events would stop flowing while the arm moves.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator

import grpc
import pytest
from btexec.v1 import world_pb2 as pb
from btexec.v1 import world_pb2_grpc
from btexec.world import SERVICE_NAME, WorldHandle, serve_world

LONG_MOVE = pb.MoveRobotRequest(pose=pb.Pose(x=0.3, y=0.35, z=0.8), speed=0.01, max_steps=200_000)


async def served(realtime_factor: float = 0.0) -> tuple[grpc.aio.Server, WorldHandle, str]:
    server = grpc.aio.server()
    handle = await serve_world(server, seed=0, realtime_factor=realtime_factor)
    port = server.add_insecure_port("127.0.0.1:0")
    await server.start()
    return server, handle, f"127.0.0.1:{port}"


@pytest.fixture
async def stub() -> AsyncIterator[world_pb2_grpc.WorldServiceAsyncStub]:
    server, handle, address = await served()
    assert handle.service_name == SERVICE_NAME == "btexec.v1.WorldService"
    try:
        async with grpc.aio.insecure_channel(address) as channel:
            yield world_pb2_grpc.WorldServiceStub(channel)
    finally:
        await server.stop(0)
        await handle.close()


async def test_the_loop_answers_other_calls_during_a_long_move(
    stub: world_pb2_grpc.WorldServiceAsyncStub,
) -> None:
    move = asyncio.ensure_future(stub.MoveRobot(LONG_MOVE))
    answered_while_moving = 0
    while not move.done():
        await stub.ReadIo(pb.ReadIoRequest())
        answered_while_moving += not move.done()
    result = await move
    assert result.position_error <= 0.005
    # Calls answered before the move's own answer came: the loop was not held by the move
    # (held, the first ReadIo would have waited for the move's end). How fast they came is
    # bench/'s to measure, not a test's.
    assert answered_while_moving > 20, f"only {answered_while_moving} ReadIo during the move"


async def test_realtime_factor_paces_motions() -> None:
    server, handle, address = await served(realtime_factor=4.0)
    try:
        async with grpc.aio.insecure_channel(address) as channel:
            stub = world_pb2_grpc.WorldServiceStub(channel)
            started = time.perf_counter()
            await stub.Step(pb.StepRequest(steps=240))  # 1 s simulated
            elapsed = time.perf_counter() - started
            # Pacing to the wall clock is the point, so this test reads it, with bounds a
            # loaded machine cannot cross: at 4x real time, 1 s simulated takes at least
            # 0.25 s (unpaced it takes a few ms), and well under the 4 s that pacing at a
            # quarter of real time (the factor inverted) would take.
            assert 0.24 <= elapsed < 4.0, elapsed
    finally:
        await server.stop(0)
        await handle.close()

"""Real-time checks (honest margins): the world served in-process keeps the event loop free.

The executive serves the world on its own asyncio loop with serve_world; a long move must not
stall that loop, or node-state events would stop flowing while the arm moves.
"""

from __future__ import annotations

import asyncio
import statistics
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


async def test_the_loop_stays_responsive_during_a_long_move(
    stub: world_pb2_grpc.WorldServiceAsyncStub,
) -> None:
    loop = asyncio.get_running_loop()
    started = time.perf_counter()
    move = asyncio.ensure_future(stub.MoveRobot(LONG_MOVE))
    lags: list[float] = []
    round_trips: list[float] = []
    while not move.done():
        before = loop.time()
        await asyncio.sleep(0.001)
        lags.append(loop.time() - before - 0.001)
        before = loop.time()
        await stub.ReadIo(pb.ReadIoRequest())
        round_trips.append(loop.time() - before)
    result = await move
    duration = time.perf_counter() - started
    assert result.position_error <= 0.005
    assert duration > 0.3, f"the move took only {duration:.2f} s: not a long move"
    assert len(lags) > 20
    assert statistics.median(lags) < 0.010, f"loop lag median {statistics.median(lags):.4f} s"
    assert statistics.quantiles(lags, n=20)[-1] < 0.050, f"loop lag p95 {lags}"
    assert statistics.median(round_trips) < 0.020, f"ReadIo median {round_trips}"


async def test_realtime_factor_paces_motions() -> None:
    server, handle, address = await served(realtime_factor=4.0)
    try:
        async with grpc.aio.insecure_channel(address) as channel:
            stub = world_pb2_grpc.WorldServiceStub(channel)
            started = time.perf_counter()
            await stub.Step(pb.StepRequest(steps=240))  # 1 s simulated
            elapsed = time.perf_counter() - started
            assert 0.24 <= elapsed < 2.0, elapsed
    finally:
        await server.stop(0)
        await handle.close()

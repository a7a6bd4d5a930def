"""The world camera as a stream of frames shared by every browser watching.

The world renders one snapshot at a time on the thread that also steps the physics, so each
browser asking for its own frames would slow the cell and each other. One pump per session
token keeps a single RenderSnapshot in flight while anyone watched within the last IDLE
seconds; browsers long-poll for a frame newer than the one they have.
"""

from __future__ import annotations

import asyncio
import contextlib

import grpc
from btexec.server.web.gateway import CALL_TIMEOUT, Gateway, Metadata, token_metadata
from btexec.v1 import world_pb2

# Small enough to render in ~100 ms on a busy two-core machine (5+ frames/s), large enough to
# see the gripper; the page scales it up.
WIDTH, HEIGHT = 256, 192
# At most this many frames per second, so an idle fast world is not rendered flat out.
MAX_RATE = 12.0
# The pump stops this long after the last browser asked.
IDLE = 3.0


class _Pump:
    def __init__(self, gateway: Gateway, metadata: Metadata) -> None:
        self._gateway = gateway
        self._metadata = metadata
        self.number = 0
        self.png = b""
        self.error: grpc.RpcError | None = None
        self._changed = asyncio.Condition()
        self._asked = 0.0
        self._task: asyncio.Task[None] | None = None

    async def frame_after(self, after: int, timeout: float) -> tuple[int, bytes]:
        loop = asyncio.get_running_loop()
        self._asked = loop.time()
        if self._task is None or self._task.done():
            self.error = None
            self._task = asyncio.create_task(self._run())
        async with self._changed:
            await asyncio.wait_for(
                self._changed.wait_for(lambda: self.number > after or self.error is not None),
                timeout,
            )
        if self.error is not None and self.number <= after:
            raise self.error
        return self.number, self.png

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        while loop.time() - self._asked < IDLE:
            began = loop.time()
            try:
                answer = await self._gateway.world.RenderSnapshot(
                    world_pb2.RenderSnapshotRequest(width=WIDTH, height=HEIGHT),
                    metadata=self._metadata,
                    timeout=CALL_TIMEOUT,
                )
            except grpc.RpcError as error:
                async with self._changed:
                    self.error = error
                    self._changed.notify_all()
                return
            async with self._changed:
                self.number += 1
                self.png = answer.png
                self._changed.notify_all()
            await asyncio.sleep(max(0.0, 1.0 / MAX_RATE - (loop.time() - began)))

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task


class Camera:
    """The pumps, one per session token (a frame is fetched with its viewer's own token)."""

    def __init__(self, gateway: Gateway) -> None:
        self._gateway = gateway
        self._pumps: dict[str, _Pump] = {}

    async def frame_after(self, token: str, after: int, timeout: float = 10.0) -> tuple[int, bytes]:
        pump = self._pumps.get(token)
        if pump is None:
            pump = self._pumps[token] = _Pump(self._gateway, token_metadata(token))
        return await pump.frame_after(after, timeout)

    async def stop(self) -> None:
        for pump in self._pumps.values():
            await pump.stop()

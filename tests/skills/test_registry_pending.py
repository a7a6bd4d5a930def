"""SkillRegistry in this process: registrations in flight, their bound, and watching a
server that has no health service. Servers that never answer are sockets made here."""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import grpc
import pytest
from btexec.server.skill_registry import (
    SkillRegistry,
    SkillServerUnavailable,
    TooManyRegistrations,
)
from btexec.skills.service import SkillServicer
from btexec.v1 import skill_pb2, skill_pb2_grpc

from tests.skills.conftest import BlackHole, black_holes
from tests.skills.extra_skills import returns_none, show_context

SERVING = skill_pb2.SKILL_SERVER_STATE_SERVING
UNAVAILABLE = skill_pb2.SKILL_SERVER_STATE_UNAVAILABLE


async def dialed(hole: BlackHole) -> None:
    assert await asyncio.to_thread(hole.dialed.wait, 20), f"{hole.address} never dialed"


async def test_registrations_to_one_address_share_one_attempt() -> None:
    registry = SkillRegistry()
    try:
        with black_holes(1) as (hole,):
            first = asyncio.create_task(registry.add_server(hole.address, 30))
            await dialed(hole)
            with pytest.raises(SkillServerUnavailable) as raised:
                await registry.add_server(hole.address, 0.2)
            assert str(raised.value) == (
                f"skill server {hole.address} did not describe its skills within 0.2 s"
            )
            assert not first.done()  # the joiner gave up; the attempt goes on
            assert len(hole.accepted) == 1  # one channel, one connection
            first.cancel()
    finally:
        await registry.close()


async def test_past_the_bound_a_new_address_is_refused_but_a_pending_one_is_joined() -> None:
    registry = SkillRegistry(max_pending=2)
    try:
        with black_holes(3) as holes:
            pending = [asyncio.create_task(registry.add_server(h.address, 30)) for h in holes[:2]]
            for hole in holes[:2]:
                await dialed(hole)
            with pytest.raises(TooManyRegistrations) as raised:
                await registry.add_server(holes[2].address, 30)
            assert str(raised.value).startswith(
                "2 skill server registrations are already pending (the limit)"
            )
            with pytest.raises(SkillServerUnavailable):  # joined, then its own deadline
                await registry.add_server(holes[0].address, 0.1)
            assert not holes[2].dialed.is_set()
            assert not any(task.done() for task in pending)
            await registry.close()  # cancels what is pending
            assert all(task.cancelled() for task in pending)
    finally:
        await registry.close()


@asynccontextmanager
async def skills_without_health(port: int = 0) -> AsyncIterator[str]:
    """A SkillService with no health service (like a server not built on btexec.skills)."""
    server = grpc.aio.server(options=[("grpc.so_reuseport", 0)])
    skill_pb2_grpc.add_SkillServiceServicer_to_server(
        SkillServicer([show_context, returns_none]), server
    )
    bound = server.add_insecure_port(f"127.0.0.1:{port}")
    await server.start()
    try:
        yield f"127.0.0.1:{bound}"
    finally:
        await server.stop(None)


async def wait_for_state(registry: SkillRegistry, address: str, state: int) -> None:
    deadline = time.monotonic() + 30
    while (server := registry.server(address)) is None or server.state != state:
        assert time.monotonic() < deadline, f"{address} never {state}: {server}"
        await asyncio.sleep(0.01)


async def test_a_server_without_health_is_watched_through_its_connection() -> None:
    registry = SkillRegistry()
    try:
        async with skills_without_health() as address:
            await registry.add_server(address)
            await wait_for_state(registry, address, SERVING)
        await wait_for_state(registry, address, UNAVAILABLE)
        port = int(address.rsplit(":", 1)[1])
        async with skills_without_health(port):
            await wait_for_state(registry, address, SERVING)
            described = registry.server(address)
            assert described is not None and described.skill_set_change == ""
    finally:
        await registry.close()

"""Watching one registered skill server: is it there, and has it come back?

The signal is the standard gRPC health service's Watch stream on the registry's channel to
the server. The stream breaks the moment the server's process dies or its connection drops,
and says NOT_SERVING while a server drains before it stops. Once the server was reported
unavailable, a new stream is started with wait_for_ready: it begins only once gRPC's own
reconnection (with its backoff) reaches a server on that address again, perhaps a new
process, and the registry then describes its skills anew. No polling, and no timer decides
that a server is gone. A server without a health service (UNIMPLEMENTED) is watched through
the channel's connectivity state.
"""

from __future__ import annotations

import asyncio
from typing import Protocol

import grpc
from btexec.server.skill_errors import SkillServerUnavailable
from btexec.v1 import skill_pb2
from grpc_health.v1 import health_pb2, health_pb2_grpc

SKILL_SERVICE = skill_pb2.DESCRIPTOR.services_by_name["SkillService"].full_name
_Status = health_pb2.HealthCheckResponse
# Replies that mean "it answers": SERVICE_UNKNOWN is a health service that does not report
# SkillService by name, which still proves the server is up.
_UP = (_Status.SERVING, _Status.SERVICE_UNKNOWN)
# Pauses between streams that end while the server is reachable (e.g. one that closes the
# stream at once); a server that is down is waited for by gRPC's reconnection instead.
MIN_PAUSE = 0.05
MAX_PAUSE = 2.0


class ServerEvents(Protocol):
    """What the watcher tells the registry."""

    async def serving(self) -> None:
        """The server answers (again). Raises SkillServerUnavailable if it cannot be
        described; the watcher then tries again on a new stream."""

    def unavailable(self, why: str) -> None:
        """The server cannot be used, for the reason `why`."""


async def watch(channel: grpc.aio.Channel, events: ServerEvents) -> None:
    """Reports the server's state changes to `events` until cancelled."""
    stub = health_pb2_grpc.HealthStub(channel)
    request = health_pb2.HealthCheckRequest(service=SKILL_SERVICE)
    pause = MIN_PAUSE
    down = False  # reported unavailable: then a new stream may wait for the server to return
    while True:
        # While the server counts as serving, a stream that cannot start must fail at once
        # (a server that died before answering the first one would be waited for forever).
        call = stub.Watch(request, wait_for_ready=down)
        try:
            async for reply in call:
                if reply.status in _UP:
                    await events.serving()
                    pause = MIN_PAUSE
                    down = False
                else:
                    events.unavailable(f"it reports {_Status.ServingStatus.Name(reply.status)}")
                    down = True
            why = "it ended its health stream"
        except grpc.aio.AioRpcError as error:
            if error.code() == grpc.StatusCode.UNIMPLEMENTED:
                await _watch_connectivity(channel, events)
                return
            why = f"{error.code().name}: {error.details()}"
        except SkillServerUnavailable as error:
            why = str(error)
        finally:
            call.cancel()
        events.unavailable(why)
        down = True
        await asyncio.sleep(pause)
        pause = min(pause * 2, MAX_PAUSE)


async def _watch_connectivity(channel: grpc.aio.Channel, events: ServerEvents) -> None:
    """For servers without a health service: a lost connection means unavailable, a new
    one means it is back."""
    ready = grpc.ChannelConnectivity.READY
    state = channel.get_state(try_to_connect=True)
    was_ready = False
    while True:
        if state == ready and not was_ready:
            try:
                await events.serving()
            except SkillServerUnavailable as error:
                events.unavailable(str(error))
        elif state != ready and was_ready:
            events.unavailable("its connection closed")
        elif state == grpc.ChannelConnectivity.TRANSIENT_FAILURE:
            events.unavailable("it cannot be connected to")
        was_ready = state == ready
        await channel.wait_for_state_change(state)
        state = channel.get_state(try_to_connect=True)

"""WatchOperationBatches streams of an operation watched several times are paced while the
loop runs late (services/watch_pacing.py): fewer messages, never other events.

The gate is checked on its own; the streams run against the real OperationManager and
ExecutiveService in process, with the loop-lag probe's last reading set by the test (late
or on time) instead of measured, so which streams are paced does not depend on the machine.
"""

from __future__ import annotations

import asyncio
from typing import Any

import pytest
from btexec.server.loop_lag import LoopLagMonitor
from btexec.server.operations import OperationManager
from btexec.server.services.executive_service import ExecutiveService
from btexec.server.services.watch_pacing import LATE, PACE, WatchPacing
from btexec.server.services.watchers import Watchers
from btexec.server.store.memory import MemoryStore
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

from tests.server.scripted import ScriptedSkills, resolve, seq, task


class Context:
    """What the watch handlers use of a gRPC context; an abort fails the test."""

    async def send_initial_metadata(self, metadata: Any) -> None:
        """The stream is in place (the handler sends its headers before any event)."""

    def time_remaining(self) -> float | None:
        return None

    async def abort(self, code: Any, details: str) -> None:
        raise AssertionError(f"{code}: {details}")


def lagging(seconds: float) -> LoopLagMonitor:
    monitor = LoopLagMonitor()
    monitor.last = seconds
    return monitor


def test_only_a_late_loop_and_a_shared_operation_pace_a_stream() -> None:
    watchers = Watchers(100, 100)
    late, on_time = WatchPacing(lagging(LATE * 5), watchers), WatchPacing(lagging(0.0), watchers)
    watchers.acquire("once")
    watchers.acquire("twice")
    watchers.acquire("twice")
    assert late.delay("once") == 0.0  # a lone watcher is never held back
    assert late.delay("twice") == PACE
    assert on_time.delay("twice") == 0.0  # an executive on time sends each batch at once
    watchers.release("twice")
    assert late.delay("twice") == 0.0


async def watch(service: ExecutiveService, name: str) -> list[list[int]]:
    """One WatchOperationBatches stream to its end: the sequences of each message."""
    request = ex.WatchOperationBatchesRequest(name=name)
    return [
        [e.sequence for e in m.events]
        async for m in service.WatchOperationBatches(request, Context())
    ]  # type: ignore[arg-type]


@pytest.mark.parametrize("lag", [LATE * 5, 0.0], ids=["late", "on-time"])
async def test_paced_streams_get_every_event_in_order_and_the_lone_one_too(lag: float) -> None:
    """Three streams on one operation whose Sequence commits a batch per loop turn, plus
    one stream alone on another: every stream gets every committed event once, in order,
    in contiguous messages, whether the loop is late (the shared ones paced) or not."""
    skills = ScriptedSkills()
    release = asyncio.Event()

    async def hold(params: dict[str, Any]) -> dict[str, Any]:
        await release.wait()
        return {}

    skills.skills["hold"] = hold
    manager = OperationManager(skills, resolve, MemoryStore())  # type: ignore[arg-type]
    service = ExecutiveService(manager, lagging(lag))
    assert service.pacing is not None
    decided: list[tuple[str, float]] = []
    gate = service.pacing.delay

    def recorded_delay(operation_id: str) -> float:
        decided.append((operation_id, gate(operation_id)))
        return decided[-1][1]

    service.pacing.delay = recorded_delay  # type: ignore[method-assign]
    root = seq(task("hold"), *[task("echo", text=str(i)) for i in range(30)])
    shared = manager.create(bt.BehaviorTree(name="shared", root=root))
    alone = manager.create(bt.BehaviorTree(name="alone", root=seq(task("hold"), task("echo"))))
    streams = [asyncio.create_task(watch(service, shared.name)) for _ in range(3)]
    streams.append(asyncio.create_task(watch(service, alone.name)))
    while service.watchers.total < 4:  # every stream in place before the runs begin
        await asyncio.sleep(0)
    manager.start(shared.id)
    manager.start(alone.id)
    release.set()
    received = await asyncio.gather(*streams)
    for operation, messages in zip([shared] * 3 + [alone], received, strict=True):
        recorded = [record.sequence for record in operation.log.records]
        assert [s for message in messages for s in message] == recorded
        assert all(message == list(range(message[0], message[-1] + 1)) for message in messages)
    assert manager.operations[shared.id].state == ex.OPERATION_STATE_SUCCEEDED
    paced = {ident for ident, delay in decided if delay}
    assert paced == ({shared.id} if lag else set())  # the lone stream never waits
    await manager.close()

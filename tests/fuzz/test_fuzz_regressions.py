"""Bugs the fuzz test found, each pinned by a deterministic in-process test.

1. A cancel racing a Parallel branch's end (seed 2 case 565: CANCELING -> FAILED).
   CancelOperation marks every RUNNING node CANCELING at once, but asyncio delivers the
   cancellation task by task: a Parallel branch runs in its own task, which may still
   finish on its own before the cancel reaches it. Such a node went CANCELING ->
   SUCCEEDED/FAILED, against the node-state machine (CANCELING -> CANCELED).
"""

from __future__ import annotations

import asyncio
from typing import Any

from btexec.server.operations import OperationManager
from btexec.server.store.memory import MemoryStore
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

from tests.server.scripted import ScriptedSkills, par, resolve, seq, task, tree

S = bt.NodeState


async def test_a_branch_that_ends_as_the_cancel_lands_ends_canceled() -> None:
    entered = asyncio.Event()
    gate = asyncio.Event()

    async def gated(params: dict[str, Any]) -> dict[str, Any]:
        entered.set()
        await gate.wait()
        return {}

    skills = ScriptedSkills()
    skills.skills["gate"] = gated
    manager = OperationManager(skills, resolve, MemoryStore())  # type: ignore[arg-type]
    try:
        root = par(
            seq(task("gate", name="gate"), name="branch"),
            task("sleep", name="nap", seconds=30),
        )
        operation = manager.create(tree(root))
        manager.start(operation.id)
        await entered.wait()
        gate.set()  # the branch's task resumes first, before the cancel has reached it
        manager.cancel(operation.id)
        await operation.done.wait()
        await operation.log.wait_committed(operation.log.last_sequence)
        for name in ("gate", "branch", "nap"):
            states = [e.new_state for e in operation.log.records if e.node_name == name]
            assert states[-2:] == [S.NODE_STATE_CANCELING, S.NODE_STATE_CANCELED], name
        assert operation.state == ex.OPERATION_STATE_CANCELED
    finally:
        await manager.close()

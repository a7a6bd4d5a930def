"""Bugs the fuzz test found, each pinned by a deterministic in-process test.

1. A cancel racing a Parallel branch's end (seed 2 case 565: CANCELING -> FAILED).
   CancelOperation marks every RUNNING node CANCELING at once, but asyncio delivers the
   cancellation task by task: a Parallel branch runs in its own task, which may still
   finish on its own before the cancel reaches it. Such a node went CANCELING ->
   SUCCEEDED/FAILED, against the node-state machine (CANCELING -> CANCELED).
2. A CEL bool written into a Loop counter counted as 1 (seed 6 case 926: a Loop of
   max_times 3 whose body writes `m = true` never ended). celpy's BoolType subclasses int,
   so the counter read took it for a number and moved the loop back on every iteration.
3. A Data node or a Task assignment costlier than the loop's inline share of CEL failed
   ("cel inline cost", seed 13 case 928) where a condition of the same cost runs in slices:
   both evaluated synchronously.
4. Held nodes went on before the operation said RUNNING (seed 19 case 1179: a Debug node
   and a Parallel sibling held with it; the first to wake ran while the operation was still
   SUSPENDED, the last one's wake-up made it RUNNING). Worse, a Debug node reached right
   after ResumeOperation, before the held nodes had woken, slipped through the old
   suspension: the breakpoint never suspended the operation.
5. A node woken by a resume slipped past a suspension a sibling had begun since (seed
   3849242366 case 1036: a Parallel's Debug child and an empty Sequence held at their node
   boundary together; on resume the Debug woke first and suspended again, and the Sequence,
   woken from the ended suspension, was SELECTED while the operation was SUSPENDED).
"""

from __future__ import annotations

import asyncio
from typing import Any

from btexec.server.events import to_proto
from btexec.server.operations import Operation, OperationManager
from btexec.server.store.memory import MemoryStore
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

from tests.fuzz import invariants as inv
from tests.server.scripted import (
    ScriptedSkills,
    data_cel,
    debug,
    loop,
    par,
    resolve,
    seq,
    task,
    tree,
)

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
    manager = OperationManager(skills, resolve, MemoryStore())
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


async def test_a_bool_written_into_a_loop_counter_is_not_a_count() -> None:
    manager = OperationManager(ScriptedSkills(), resolve, MemoryStore())
    try:
        root = loop(data_cel("m", "true", name="write"), max_times=3, key="m")
        operation = manager.create(tree(root))
        manager.start(operation.id)
        await asyncio.wait_for(operation.done.wait(), 10)  # it never ended before the fix
        writes = [e for e in operation.log.records if e.node_name == "write"]
        assert operation.state == ex.OPERATION_STATE_SUCCEEDED
        assert sum(e.new_state == S.NODE_STATE_SUCCEEDED for e in writes) == 3
    finally:
        await manager.close()


COSTLY = (
    "[" + ", ".join(str(i) for i in range(100)) + "].map(x, [x, x, x, x, x, x])"
    ".map(y, y.size()).size()"
)
"""About 3,200 cost units: more than the inline share, far below the limit."""


async def test_data_nodes_and_assignments_over_the_inline_cel_share_run_in_slices() -> None:
    skills = ScriptedSkills()
    manager = OperationManager(skills, resolve, MemoryStore())
    try:
        root = seq(data_cel("count", COSTLY), task("echo", assign={"n": COSTLY}))
        operation = manager.create(tree(root))
        manager.start(operation.id)
        await operation.done.wait()
        assert operation.failure is None, operation.failure
        assert skills.called("echo") == [{**skills.called("echo")[0], "n": 100}]
        assert int(operation.blackboard["count"]) == 100
    finally:
        await manager.close()


async def _state(operation: Operation, state: int) -> None:
    while operation.state != state:
        await asyncio.sleep(0)


def _stream_problems(operation: Operation) -> list[str]:
    events = [to_proto(record) for record in operation.log.records]
    known = {(r.tree_id, r.node_id) for r in operation.log.records if r.node_id}
    return inv.check_events(events, operation.name, 1, 1, inv.OP_ACCEPTED, known)[0]


async def test_a_breakpoint_reached_just_after_a_resume_suspends_again() -> None:
    entered = asyncio.Event()
    gate = asyncio.Event()

    async def gated(params: dict[str, Any]) -> dict[str, Any]:
        entered.set()
        await gate.wait()
        return {}

    skills = ScriptedSkills()
    skills.skills["gate"] = gated
    manager = OperationManager(skills, resolve, MemoryStore())
    try:
        root = par(seq(task("gate"), debug(name="second")), debug(name="first"))
        operation = manager.create(tree(root))
        manager.start(operation.id)
        await entered.wait()  # the gate branch is in its skill call, not at a node boundary
        # Held by "first"; SUSPENDING while the gate's call is in flight.
        await _state(operation, ex.OPERATION_STATE_SUSPENDING)
        gate.set()  # "second" is reached in the very step after the resume
        manager.resume(operation.id)
        assert operation.state == ex.OPERATION_STATE_RUNNING  # before any held node goes on
        await _state(operation, ex.OPERATION_STATE_SUSPENDED)  # held by "second" (it slipped)
        manager.resume(operation.id)
        await operation.done.wait()
        assert operation.state == ex.OPERATION_STATE_SUCCEEDED
        assert _stream_problems(operation) == []
    finally:
        await manager.close()


async def test_nodes_held_together_go_on_once_the_operation_runs() -> None:
    manager = OperationManager(ScriptedSkills(), resolve, MemoryStore())
    try:
        root = par(debug(name="held"), seq(task("echo"), name="sibling"))
        operation = manager.create(tree(root))
        manager.start(operation.id)
        await _state(operation, ex.OPERATION_STATE_SUSPENDED)
        manager.resume(operation.id)
        await operation.done.wait()
        await operation.log.wait_committed(operation.log.last_sequence)
        assert operation.state == ex.OPERATION_STATE_SUCCEEDED
        assert _stream_problems(operation) == []
    finally:
        await manager.close()


async def test_a_node_woken_by_a_resume_joins_a_suspension_begun_since() -> None:
    manager = OperationManager(ScriptedSkills(), resolve, MemoryStore())
    try:
        # All three wait at their node boundary while "first" holds; on resume "second"
        # wakes before "third" and holds again.
        root = par(debug(name="first"), debug(name="second"), seq(task("echo"), name="third"))
        operation = manager.create(tree(root))
        manager.start(operation.id)
        await _state(operation, ex.OPERATION_STATE_SUSPENDED)
        manager.resume(operation.id)
        await _state(operation, ex.OPERATION_STATE_SUSPENDED)  # held by "second"
        manager.resume(operation.id)
        await operation.done.wait()
        await operation.log.wait_committed(operation.log.last_sequence)
        assert operation.state == ex.OPERATION_STATE_SUCCEEDED
        assert _stream_problems(operation) == []
    finally:
        await manager.close()

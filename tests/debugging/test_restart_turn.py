"""Unit tests (in-process, scripted skills) of the moment between a restart from SUSPENDED
ending the suspended execution and starting the next: a CancelOperation then calls the
restart off; without one the next execution starts. A real executive cannot be made to hit
that moment on purpose; here both calls come before the event loop runs again."""

from __future__ import annotations

from btexec.server.operations import CANCELED, OP_CANCELING, SUSPENDED, Operation, OperationManager
from btexec.server.services.debug_service import start_with
from btexec.server.store.memory import MemoryStore
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex

from tests.server.scripted import ScriptedSkills, resolve, seq, task, tree


async def _suspended(manager: OperationManager) -> tuple[Operation, bt.Node]:
    """An operation held at a BEFORE breakpoint on its second Task."""
    second = task("echo", key="b", text="b", name="second")
    second.decorators.breakpoint = bt.BREAKPOINT_TYPE_BEFORE
    first = task("echo", key="a", text="a", name="first")
    operation = manager.create(tree(seq(first, second)))
    manager.start(operation.id)
    while operation.state != SUSPENDED:
        await operation.log.changed()
    return operation, first


def _restart_request(operation: Operation, node: bt.Node) -> ex.StartOperationRequest:
    request = ex.StartOperationRequest(name=operation.name, keep_blackboard=True)
    request.recovery_nodes.add(tree_id=operation.compiled.tree.tree_id, node_id=node.id)
    return request


async def test_a_cancel_before_the_next_execution_starts_calls_the_restart_off() -> None:
    manager = OperationManager(ScriptedSkills(), resolve, MemoryStore())
    operation, first = await _suspended(manager)
    start_with(manager, _restart_request(operation, first))(operation.id)
    assert operation.state == OP_CANCELING and operation.turning is not None
    manager.cancel(operation.id)  # before the suspended execution has even ended
    record = await manager.settled(operation)  # what the CancelOperation answer says
    assert (record.state, record.execution) == (CANCELED, 1)
    assert operation.turning is None and not operation.debug.pending
    await manager.close()


async def test_without_a_cancel_the_next_execution_starts_from_the_node() -> None:
    manager = OperationManager(ScriptedSkills(), resolve, MemoryStore())
    operation, first = await _suspended(manager)
    start_with(manager, _restart_request(operation, first))(operation.id)
    record = await manager.settled(operation)  # what the StartOperation answer says
    assert record.execution == 2 and record.state != CANCELED
    await manager.close()

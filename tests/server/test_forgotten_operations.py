"""An operation the executive forgets is freed at once, not left for the garbage collector.

Under load (bench/memory_load.py) every forgotten operation used to be a cycle (its callbacks close
over it), so a thousand of them piled up until a full collection freed them in one go,
holding the event loop for 50-100 ms. Reference counting must free each one as it goes.
"""

from __future__ import annotations

import gc
import weakref
from collections.abc import Iterator

import pytest
from btexec.server.operations import OperationManager, Retention
from btexec.server.store.memory import MemoryStore
from btexec.v1 import executive_pb2 as ex

from .scripted import ScriptedSkills, data_cel, par, resolve, seq, task, tree


@pytest.fixture
def no_collector() -> Iterator[None]:
    """Only reference counting frees anything while the test runs."""
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


def _tree() -> object:
    """Every part that holds a callback: a skill, CEL, a blackboard write, a Parallel."""
    return tree(
        seq(
            data_cel("x", "1 + 1"),
            par(task("echo", text="a"), task("sleep", seconds=0.001)),
        )
    )


@pytest.mark.usefixtures("no_collector")
async def test_an_operation_beyond_keep_in_memory_is_freed_by_reference_counting() -> None:
    manager = OperationManager(
        ScriptedSkills(), resolve, MemoryStore(), retention=Retention(keep_in_memory=1)
    )  # type: ignore[arg-type]
    try:
        refs = []
        for _ in range(3):
            operation = manager.create(_tree())  # type: ignore[arg-type]
            manager.start(operation.id)
            await operation.done.wait()
            assert operation.state == ex.OPERATION_STATE_SUCCEEDED
            await operation.log.wait_committed(operation.log.last_sequence)
            refs.append(weakref.ref(operation))
            del operation
        await manager.writer.drain()  # the forgetting job runs after the writes before it
        assert len(manager.operations) == 1
        alive = [ref() is not None for ref in refs]
        assert alive == [False, False, True], "a forgotten operation waits for the collector"
    finally:
        await manager.close()


@pytest.mark.usefixtures("no_collector")
async def test_a_deleted_operation_is_freed_by_reference_counting() -> None:
    manager = OperationManager(ScriptedSkills(), resolve, MemoryStore())  # type: ignore[arg-type]
    try:
        operation = manager.create(_tree())  # type: ignore[arg-type]
        manager.start(operation.id)
        await operation.done.wait()
        await operation.log.wait_committed(operation.log.last_sequence)
        ref = weakref.ref(operation)
        manager.delete(operation.id)
        del operation
        await manager.writer.drain()
        assert ref() is None, "a deleted operation waits for the collector"
    finally:
        await manager.close()

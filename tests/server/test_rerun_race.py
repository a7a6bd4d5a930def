"""A rerun started the moment an execution is done belongs to itself: the finished
execution's task callback (which ends an execution cancelled before its first step) must not
end the rerun too."""

from __future__ import annotations

from btexec.server.operations import SUCCEEDED, OperationManager
from btexec.server.store.memory import MemoryStore

from tests.server.scripted import ScriptedSkills, resolve, seq, task, tree


async def test_a_rerun_right_after_done_runs_to_its_own_end() -> None:
    manager = OperationManager(ScriptedSkills(), resolve, MemoryStore())  # type: ignore[arg-type]
    operation = manager.create(tree(seq(task("echo", key="a", text="x"))))
    manager.start(operation.id)
    await operation.done.wait()  # the first task's done callback has not run yet
    manager.start(operation.id, rerun=True)
    await operation.done.wait()
    assert (operation.execution, operation.state) == (2, SUCCEEDED)
    await manager.close()

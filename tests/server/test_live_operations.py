"""One definition of a live operation: --max-live-operations and Diagnostics agree.

An ACCEPTED operation holds its tree as a running one does, so the limit counts it; the
diagnostics once counted only RUNNING, SUSPENDED and CANCELING, and an executive refusing
new operations as full reported fewer live ones than its limit.
"""

from __future__ import annotations

import pytest
from btexec.server.compiler import Limits
from btexec.server.loop_lag import LoopLagMonitor
from btexec.server.operations import ErrorKind, OperationError, OperationManager
from btexec.server.services.diagnostics_service import DiagnosticsService
from btexec.server.store.memory import MemoryStore
from btexec.v1 import diagnostics_pb2

from .scripted import ScriptedSkills, resolve, seq, task, tree


async def test_accepted_operations_are_live_for_the_limit_and_the_diagnostics() -> None:
    manager = OperationManager(
        ScriptedSkills(),  # type: ignore[arg-type]
        resolve,
        MemoryStore(),
        limits=Limits(max_live_operations=2),
    )
    diagnostics = DiagnosticsService(manager, LoopLagMonitor(), lambda: 0)
    request = diagnostics_pb2.GetDiagnosticsRequest()
    try:
        accepted = manager.create(tree(seq(task("echo", text="a"))))
        running = manager.create(tree(seq(task("sleep", seconds=30))))
        manager.start(running.id)
        with pytest.raises(OperationError) as refused:
            manager.create(tree(seq(task("echo", text="b"))))
        assert refused.value.kind == ErrorKind.EXHAUSTED
        answer = await diagnostics.GetDiagnostics(request, None)  # type: ignore[arg-type]
        assert answer.live_operations == 2, "the limit counted 2 live operations"
        assert {op.id for op in manager.live()} == {accepted.id, running.id}
        manager.cancel(running.id)
        await running.done.wait()
        answer = await diagnostics.GetDiagnostics(request, None)  # type: ignore[arg-type]
        assert answer.live_operations == 1
    finally:
        await manager.close()

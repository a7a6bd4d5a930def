"""What a running node may use: the blackboard, skills, events, suspension.

Nodes and conditions get everything through this object, never by importing
each other or the services (no import circles, easy to test).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Protocol

from btexec.server.blackboard import Blackboard
from btexec.server.events import EventLog
from btexec.v1 import skill_pb2
from google.protobuf import any_pb2
from google.protobuf.message import Message


class SkillInfoLike(Protocol):
    @property
    def parameter_class(self) -> type[Message]: ...

    @property
    def return_class(self) -> type[Message]: ...


class SkillInvoker(Protocol):
    """The executive's side of skills (btexec.server.skill_registry.SkillRegistry)."""

    def get(self, skill_id: str) -> SkillInfoLike | None: ...

    async def call(
        self,
        skill_id: str,
        parameters: Message,
        context: skill_pb2.SkillContext,
        timeout: float | None,
    ) -> any_pb2.Any: ...


class ExecutionContext:
    """One execution of one operation."""

    def __init__(
        self,
        operation: str,
        execution: int,
        blackboard: Blackboard,
        skills: SkillInvoker,
        log: EventLog,
        on_suspend: Callable[[bool], None] | None = None,
    ) -> None:
        self.operation = operation
        self.execution = execution
        self.blackboard = blackboard
        self.skills = skills
        self.log = log
        self.suspend_requested = False
        self._resumed = asyncio.Event()
        self._on_suspend = on_suspend

    async def hold(self) -> None:
        """Suspend the operation until resume() (Debug nodes, SuspendOperation)."""
        self._resumed.clear()
        if self._on_suspend is not None:
            self._on_suspend(True)
        try:
            await self._resumed.wait()
        finally:
            self.suspend_requested = False
            if self._on_suspend is not None:
                self._on_suspend(False)

    def resume(self) -> None:
        self._resumed.set()

"""What a running skill knows of its call, and how it notices cancellation."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta

from btexec.v1 import skill_pb2


@dataclass
class SkillContext:
    """The call that runs a skill: who asked (operation, tree, node), until when, and whether
    the executive has given up on it.

    `cancelled` is set when the executive cancels the call (or its deadline passes); an async
    skill is also cancelled outright, a sync skill (run in a thread) should poll
    `cancelled.is_set()`.
    """

    operation: str = ""
    tree_id: str = ""
    node_id: int = 0
    node_name: str = ""
    world_address: str = ""
    deadline: datetime | None = None
    cancelled: asyncio.Event = field(default_factory=asyncio.Event)

    @classmethod
    def from_proto(
        cls, context: skill_pb2.SkillContext, time_remaining: float | None = None
    ) -> SkillContext:
        """Builds the context of a call; without a deadline in the message, the gRPC
        deadline (time_remaining seconds from now) is used."""
        deadline: datetime | None = None
        if context.HasField("deadline"):
            deadline = context.deadline.ToDatetime(tzinfo=UTC)
        elif time_remaining is not None:
            deadline = datetime.now(UTC) + timedelta(seconds=time_remaining)
        return cls(
            operation=context.operation,
            tree_id=context.tree_id,
            node_id=context.node_id,
            node_name=context.node_name,
            world_address=context.world_address,
            deadline=deadline,
        )

    async def sleep(self, seconds: float) -> None:
        """Sleeps, but raises asyncio.CancelledError as soon as the call is cancelled."""
        if self.cancelled.is_set():
            raise asyncio.CancelledError("the skill call was cancelled")
        try:
            await asyncio.wait_for(self.cancelled.wait(), max(seconds, 0.0))
        except TimeoutError:
            return
        raise asyncio.CancelledError("the skill call was cancelled")

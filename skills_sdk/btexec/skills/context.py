"""What a running skill knows of its call, and how it notices cancellation."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from datetime import UTC, datetime, timedelta

from btexec.v1 import skill_pb2


class Cancellation(asyncio.Event):
    """`SkillContext.cancelled`: an asyncio.Event that, when set, also wakes the context's
    sleeps at once. Each sleep is a future and a loop timer, not a task waiting on the
    event under wait_for (a task, a timeout and their loop passes per sleeping call: most
    of a skill server's CPU per call in a 100-Task Parallel of sleeps)."""

    def __init__(self) -> None:
        super().__init__()
        self._sleepers: set[asyncio.Future[bool]] = set()

    def set(self) -> None:
        super().set()
        for sleeper in self._sleepers:
            if not sleeper.done():
                sleeper.set_result(True)

    async def sleep(self, seconds: float) -> bool:
        """Waits `seconds` or until set: True when it was set (the sleep is cut short)."""
        if self.is_set():
            return True
        loop = asyncio.get_running_loop()
        sleeper: asyncio.Future[bool] = loop.create_future()
        # Not max(seconds, 0): a NaN would pass and break the order of the loop's timers.
        timer = loop.call_later(seconds if seconds > 0 else 0.0, _wake, sleeper)
        self._sleepers.add(sleeper)
        try:
            return await sleeper
        finally:  # also when the sleeping task is cancelled: no timer is left behind
            timer.cancel()
            self._sleepers.discard(sleeper)


def _wake(sleeper: asyncio.Future[bool]) -> None:
    if not sleeper.done():
        sleeper.set_result(False)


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
    cancelled: asyncio.Event = field(default_factory=Cancellation)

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
        """Sleeps, but raises asyncio.CancelledError as soon as the call is cancelled
        (`cancelled` set, or the sleeping task cancelled)."""
        cancelled = self.cancelled
        if cancelled.is_set():
            raise asyncio.CancelledError("the skill call was cancelled")
        if isinstance(cancelled, Cancellation):
            if await cancelled.sleep(seconds):
                raise asyncio.CancelledError("the skill call was cancelled")
            return
        try:  # a plain asyncio.Event given by the caller
            await asyncio.wait_for(self.cancelled.wait(), max(seconds, 0.0))
        except TimeoutError:
            return
        raise asyncio.CancelledError("the skill call was cancelled")

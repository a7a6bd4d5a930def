"""What a running node may use: the blackboard, skills, events, suspension.

Nodes and conditions get everything through this object, never by importing
each other or the services (no import circles, easy to test).
"""

from __future__ import annotations

import asyncio
import time
import weakref
from collections.abc import Callable, Coroutine
from typing import TYPE_CHECKING, Any, ParamSpec, Protocol, TypeVar

from btexec.server.blackboard import Blackboard
from btexec.server.events import EventLog
from btexec.v1 import executive_pb2 as ex
from btexec.v1 import skill_pb2
from google.protobuf import any_pb2
from google.protobuf.message import Message

if TYPE_CHECKING:
    from btexec.server.debugging import Debugger

PACE_SECONDS = 0.005
P = ParamSpec("P")
R = TypeVar("R")

Cause = tuple[str, int, str, str]
"""Why a suspension began at a node: tree_id, node_id, node name, reason ("step")."""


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


RUNNING = ex.OPERATION_STATE_RUNNING
SUSPENDING = ex.OPERATION_STATE_SUSPENDING
SUSPENDED = ex.OPERATION_STATE_SUSPENDED


class _CountingSkills:
    """The skill invoker, counting the calls in flight: a suspension is SUSPENDING until the
    last of them ends, then SUSPENDED (the Task that made it is terminal by then). It refers
    to its context weakly: no reference cycle, an ended operation is freed by refcounting.
    Its `call` is the invoker's, wrapped (_counted): the signature is SkillInvoker's alone."""

    __slots__ = ("_skills", "call")

    def __init__(self, skills: SkillInvoker, context: ExecutionContext) -> None:
        self._skills = skills
        self.call = _counted(skills.call, weakref.ref(context))

    def get(self, skill_id: str) -> SkillInfoLike | None:
        return self._skills.get(skill_id)


def _counted(
    call: Callable[P, Coroutine[Any, Any, R]], context: weakref.ref[ExecutionContext]
) -> Callable[P, Coroutine[Any, Any, R]]:
    """`call`, counted in its context's in_flight while it runs (any arguments: it does not
    look at them)."""

    async def counted(*args: P.args, **kwargs: P.kwargs) -> R:
        ctx = context()
        if ctx is None:  # its execution is gone; nothing to count for
            return await call(*args, **kwargs)
        ctx.in_flight += 1
        if ctx.suspend_requested:  # a suspension requested while this Task was on its way
            ctx.report()
        try:
            return await call(*args, **kwargs)
        finally:
            ctx.in_flight -= 1
            if ctx.in_flight == 0:
                # After the calling Task's step: its terminal event comes before SUSPENDED.
                asyncio.get_running_loop().call_soon(ctx.report)

    return counted


class _Suspension:
    """One suspension of an execution: released once, by resume() or when no one holds it."""

    __slots__ = ("holders", "released")

    def __init__(self) -> None:
        self.holders = 0
        self.released = asyncio.Event()


class ExecutionContext:
    """One execution of one operation."""

    def __init__(
        self,
        operation: str,
        execution: int,
        blackboard: Blackboard,
        skills: SkillInvoker,
        log: EventLog,
        on_suspend: Callable[[ExecutionContext, ex.OperationState.ValueType], None] | None = None,
    ) -> None:
        self.operation = operation
        self.execution = execution
        self.blackboard = blackboard
        self.skills: SkillInvoker = _CountingSkills(skills, self)
        self.in_flight = 0  # skill calls not ended yet
        self._reported = RUNNING  # the state last passed to on_suspend
        self.log = log
        self.suspend_requested = False
        self._on_suspend = on_suspend
        self._held: _Suspension | None = None  # the suspension in force, if any
        # The node and reason of the suspension in force, when a node began it (debugging).
        self.suspend_cause: Cause | None = None
        # Breakpoints, steps, disabled nodes (debugging.py); None: nothing to debug.
        self.debugger: Debugger | None = None
        # When the next pace() yields (monotonic seconds): nodes compare the clock with it
        # directly (nodes/base.py), a call less per node than pace_due().
        self.pace_deadline = time.monotonic() + PACE_SECONDS

    def request_suspend(self) -> None:
        """SuspendOperation: every branch stops at its next node boundary. The operation is
        SUSPENDING at once when skills are in flight, else RUNNING until a boundary holds."""
        self.suspend_requested = True
        self.report()

    def report(self) -> None:
        """Tell on_suspend the operation state the suspension implies, when it changed:
        RUNNING (none), SUSPENDING (one requested or in force, skills still in flight),
        SUSPENDED (in force, nothing in flight)."""
        if self._held is None and not self.suspend_requested:
            state = RUNNING
        elif self._held is None:  # requested, no node boundary reached yet
            state = SUSPENDING if self.in_flight else self._reported  # RUNNING or SUSPENDING
        else:
            state = SUSPENDING if self.in_flight else SUSPENDED
        if state != self._reported:
            self._reported = state
            if self._on_suspend is not None:
                self._on_suspend(self, state)

    async def hold(self, cause: Cause | None = None) -> None:
        """Suspend the operation until resume() (Debug nodes, SuspendOperation).

        Several nodes may be held at once (Parallel branches reaching a boundary): they share
        one suspension, from the first hold to resume(). resume() ends it at once, so the
        operation is RUNNING before any held node goes on, and a node that reaches a hold
        after the resume (even before the others have woken) starts a new suspension instead
        of slipping through the old one. A suspension whose every holder was cancelled ends too.
        The first holder's cause (a breakpoint, a step) names the node in the SUSPENDING and
        SUSPENDED events. With skills in flight the operation is SUSPENDING until they end.
        """
        held = self._held
        if held is None:
            held = self._held = _Suspension()
            self.suspend_cause = cause
            self.report()
        held.holders += 1
        try:
            await held.released.wait()
        finally:
            held.holders -= 1
            if held.holders == 0 and self._held is held:  # all cancelled, none resumed
                self._end(held)

    def resume(self) -> None:
        """End the suspension in force, or the one requested and not reached yet."""
        held = self._held
        if held is not None:
            self._end(held)
        else:
            self.suspend_requested = False
            self.report()

    def _end(self, held: _Suspension) -> None:
        self._held = None
        self.suspend_requested = False
        held.released.set()
        self.report()
        self.suspend_cause = None

    def pace_due(self) -> bool:
        """Whether pace() would yield now: a call, where awaiting pace() in every node
        cost a coroutine per node (~0.3 us) for a yield every 5 ms."""
        return time.monotonic() > self.pace_deadline

    def yield_soon(self) -> None:
        """The next node boundary awaits (pace is due at once): a cancel of the running
        task from inside the run (a budget running out while an event is emitted) lands
        there, not after up to PACE_SECONDS more of nodes that never await."""
        self.pace_deadline = 0.0

    async def pace(self) -> None:
        """Let the event loop run if this execution has had it for a while.

        A node that never awaits anything real (a Loop over Data nodes, a Retry around a
        Fail) would otherwise keep the loop to itself: no cancel, no health check, no
        event delivery. Checking the clock costs ~50 ns; yielding happens every 5 ms.
        """
        if time.monotonic() > self.pace_deadline:
            await asyncio.sleep(0)
            self.pace_deadline = time.monotonic() + PACE_SECONDS

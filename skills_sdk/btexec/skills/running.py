"""Running skill calls: each in its own task, so cancellation and server shutdown reach the
skill in order (first `context.cancelled`, then the CancelledError) and are logged."""

from __future__ import annotations

import asyncio
import enum
import logging
from dataclasses import dataclass
from functools import partial
from typing import NamedTuple

from btexec.skills.context import SkillContext
from btexec.skills.definition import SkillDefinition, WrongResultType
from btexec.skills.errors import SkillError
from google.protobuf.message import Message

log = logging.getLogger("btexec.skills")


class Failure(enum.Enum):
    BROKEN = "broken"  # the skill raised something unexpected or returned the wrong type
    STOPPING = "stopping"  # the server is stopping


@dataclass(frozen=True)
class Failed:
    kind: Failure
    message: str


Outcome = Message | SkillError | Failed


class _Call(NamedTuple):
    """A call in flight: its skill, its context, and the future its caller awaits."""

    name: str
    context: SkillContext
    ended: asyncio.Future[Message]


class Started(NamedTuple):
    """A started call: the future its end goes to, and the skill's task."""

    ended: asyncio.Future[Message]
    task: asyncio.Task[Message | None]


class SkillRuns:
    """The skill calls in flight on one server."""

    def __init__(self) -> None:
        self._running: dict[asyncio.Task[Message | None], _Call] = {}
        self.stopping = False

    async def run(
        self, definition: SkillDefinition, params: Message, context: SkillContext
    ) -> Outcome:
        """The skill's result, its SkillError, or why it failed otherwise. When the calling
        task is cancelled (the client cancelled, or the deadline passed) `context.cancelled`
        is set, an async skill is cancelled (a sync one, in its thread, cannot be: it should
        poll `context.cancelled`) and the CancelledError propagates."""
        started = self.start(definition, params, context)
        if isinstance(started, Failed):
            return started
        try:
            await started.ended
        except asyncio.CancelledError:
            current = asyncio.current_task()
            if current is not None and current.cancelling():
                self.cancel(definition, started.task, context)
                raise
        except Exception:  # how the skill ended: ended_outcome reads it from the future
            pass
        return self.ended_outcome(definition, context, started.ended)

    def start(
        self, definition: SkillDefinition, params: Message, context: SkillContext
    ) -> Started | Failed:
        """Starts the skill in its own task: `ended` is done when it is (read it with
        ended_outcome), and `cancel` stops it. Without a coroutine of its own, so that
        ExecuteSkillCalls starts a call and hands its end over without a task per call
        besides the skill's (call_stream.py)."""
        if self.stopping:
            return Failed(Failure.STOPPING, "the skill server is stopping")
        if log.isEnabledFor(logging.DEBUG):
            log.debug("skill '%s' started (%s)", definition.name, who(context))
        # The skill's task hands its end to `ended` itself; the caller awaits that, not the
        # task, so cancelling the caller does not reach the skill before `context.cancelled`
        # (as asyncio.shield would, at one more future, callback and loop pass per call).
        loop = asyncio.get_running_loop()
        ended: asyncio.Future[Message] = loop.create_future()
        task = loop.create_task(self._ending_into(ended, definition, params, context))
        self._running[task] = _Call(definition.name, context, ended)
        return Started(ended, task)

    def ended_outcome(
        self, definition: SkillDefinition, context: SkillContext, ended: asyncio.Future[Message]
    ) -> Outcome:
        """How a started call ended (its `ended` done, and not by the caller's cancel):
        the result, the SkillError, or why it failed. A BaseException that is not an
        Exception (KeyboardInterrupt, SystemExit) is raised again: the loop's to see."""
        if ended.cancelled():
            if self.stopping:
                return Failed(
                    Failure.STOPPING,
                    f"the skill server stopped; skill '{definition.name}' was cancelled",
                )
            return Failed(
                Failure.BROKEN,
                f"skill '{definition.name}' raised CancelledError without being cancelled",
            )
        error = ended.exception()
        if error is None:
            return ended.result()
        if isinstance(error, SkillError):
            return error
        if isinstance(error, WrongResultType):
            return Failed(Failure.BROKEN, str(error))
        if not isinstance(error, Exception):
            raise error
        log.error("skill '%s' raised (%s)", definition.name, who(context), exc_info=error)
        return Failed(
            Failure.BROKEN, f"skill '{definition.name}' raised {type(error).__name__}: {error}"
        )

    async def _ending_into(
        self,
        ended: asyncio.Future[Message],
        definition: SkillDefinition,
        params: Message,
        context: SkillContext,
    ) -> Message | None:
        """Runs the skill and gives how it ended to `ended`. Once the caller, cancelled, has
        stopped waiting, the task ends as the skill did instead (for _log_stopped). The task
        leaves `_running` itself: no done callback, no loop pass for it."""
        try:
            result = await definition.run(params, context)
        except asyncio.CancelledError:
            ended.cancel()
            raise
        except Exception as error:
            if ended.cancelled():
                raise
            ended.set_exception(error)
            return None
        except BaseException as error:  # KeyboardInterrupt, SystemExit: the loop's to see
            if not ended.done():
                ended.set_exception(error)
            raise
        finally:
            self._running.pop(asyncio.current_task(), None)  # type: ignore[arg-type]
        if not ended.done():
            ended.set_result(result)
        return result

    async def wait_idle(self, timeout: float) -> None:
        """Waits up to `timeout` seconds for the calls in flight to end."""
        if self._running and timeout > 0:
            await asyncio.wait(list(self._running), timeout=timeout)

    def cancel_all(self) -> None:
        """Cancels every call in flight (their callers get a STOPPING failure)."""
        self.stopping = True
        for task, call in list(self._running.items()):
            call.context.cancelled.set()
            task.cancel()
            task.add_done_callback(partial(_log_stopped, call.name, call.context))
            task.add_done_callback(self._stopped)

    def cancel(
        self,
        definition: SkillDefinition,
        task: asyncio.Task[Message | None],
        context: SkillContext,
    ) -> None:
        """The caller gave up on a started call: `context.cancelled` first, then (async
        skills) the CancelledError; how the skill stops is logged."""
        context.cancelled.set()
        if definition.is_async:
            task.cancel()
        task.add_done_callback(partial(_log_stopped, definition.name, context))
        task.add_done_callback(self._stopped)

    def _stopped(self, task: asyncio.Future[Message | None]) -> None:
        """A cancelled call's end. A task cancelled before its first step never ran
        _ending_into: it is forgotten, and its caller stops waiting, here."""
        call = self._running.pop(task, None)  # type: ignore[call-overload]
        if call is not None:
            call.ended.cancel()


def who(context: SkillContext) -> str:
    return f"operation '{context.operation}', node {context.node_id} '{context.node_name}'"


def _log_stopped(name: str, context: SkillContext, task: asyncio.Future[Message | None]) -> None:
    """Logs that a cancelled skill has stopped, and how (consuming its outcome)."""
    if task.cancelled():
        how = "cancelled"
    elif (error := task.exception()) is not None:
        how = f"raised {type(error).__name__}: {error}"
    else:
        how = "returned (its result is dropped)"
    log.info("skill '%s' stopped after cancellation: %s (%s)", name, how, who(context))

"""Running skill calls: each in its own task, so cancellation and server shutdown reach the
skill in order (first `context.cancelled`, then the CancelledError) and are logged."""

from __future__ import annotations

import asyncio
import enum
import logging
from collections.abc import Awaitable
from dataclasses import dataclass
from functools import partial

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


class SkillRuns:
    """The skill calls in flight on one server."""

    def __init__(self) -> None:
        self._running: dict[asyncio.Future[Message], tuple[str, SkillContext]] = {}
        self.stopping = False

    async def run(
        self, definition: SkillDefinition, params: Message, context: SkillContext
    ) -> Outcome:
        """The skill's result, its SkillError, or why it failed otherwise. When the calling
        task is cancelled (the client cancelled, or the deadline passed) `context.cancelled`
        is set, an async skill is cancelled (a sync one, in its thread, cannot be: it should
        poll `context.cancelled`) and the CancelledError propagates."""
        if self.stopping:
            return Failed(Failure.STOPPING, "the skill server is stopping")
        if log.isEnabledFor(logging.DEBUG):
            log.debug("skill '%s' started (%s)", definition.name, who(context))
        # The skill's task hands its end to `ended` itself; the caller awaits that, not the
        # task, so cancelling the caller does not reach the skill before `context.cancelled`
        # (as asyncio.shield would, at one more future, callback and loop pass per call).
        loop = asyncio.get_running_loop()
        ended: asyncio.Future[Message] = loop.create_future()
        task = loop.create_task(_ending_into(ended, definition.run(params, context)))
        self._running[task] = (definition.name, context)
        task.add_done_callback(self._finished)
        try:
            return await ended
        except asyncio.CancelledError:
            current = asyncio.current_task()
            if current is not None and current.cancelling():
                _cancel(definition, task, context)
                raise
            if self.stopping:
                return Failed(
                    Failure.STOPPING,
                    f"the skill server stopped; skill '{definition.name}' was cancelled",
                )
            return Failed(
                Failure.BROKEN,
                f"skill '{definition.name}' raised CancelledError without being cancelled",
            )
        except SkillError as error:
            return error
        except WrongResultType as error:
            return Failed(Failure.BROKEN, str(error))
        except Exception as error:
            log.exception("skill '%s' raised (%s)", definition.name, who(context))
            return Failed(
                Failure.BROKEN, f"skill '{definition.name}' raised {type(error).__name__}: {error}"
            )

    def _finished(self, task: asyncio.Future[Message]) -> None:
        self._running.pop(task)
        if not task.cancelled():
            task.exception()  # its outcome went to the caller through `ended`: seen

    async def wait_idle(self, timeout: float) -> None:
        """Waits up to `timeout` seconds for the calls in flight to end."""
        if self._running and timeout > 0:
            await asyncio.wait(list(self._running), timeout=timeout)

    def cancel_all(self) -> None:
        """Cancels every call in flight (their callers get a STOPPING failure)."""
        self.stopping = True
        for task, (name, context) in list(self._running.items()):
            context.cancelled.set()
            task.cancel()
            task.add_done_callback(partial(_log_stopped, name, context))


async def _ending_into(ended: asyncio.Future[Message], run: Awaitable[Message]) -> Message:
    """Runs the skill and gives how it ended to `ended` (unless the caller, cancelled, has
    stopped waiting); the task ends the same way, for the log of a cancelled call."""
    try:
        result = await run
    except asyncio.CancelledError:
        ended.cancel()
        raise
    except BaseException as error:
        if not ended.done():
            ended.set_exception(error)
        raise
    if not ended.done():
        ended.set_result(result)
    return result


def _cancel(
    definition: SkillDefinition, task: asyncio.Future[Message], context: SkillContext
) -> None:
    context.cancelled.set()
    if definition.is_async:
        task.cancel()
    task.add_done_callback(partial(_log_stopped, definition.name, context))


def who(context: SkillContext) -> str:
    return f"operation '{context.operation}', node {context.node_id} '{context.node_name}'"


def _log_stopped(name: str, context: SkillContext, task: asyncio.Future[Message]) -> None:
    """Logs that a cancelled skill has stopped, and how (consuming its outcome)."""
    if task.cancelled():
        how = "cancelled"
    elif (error := task.exception()) is not None:
        how = f"raised {type(error).__name__}: {error}"
    else:
        how = "returned (its result is dropped)"
    log.info("skill '%s' stopped after cancellation: %s (%s)", name, how, who(context))

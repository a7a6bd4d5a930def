"""Structured failure statuses: what a failure carries, what on_failure writes, what
status_match matches.

Every Failure carries an ExtendedStatus, made where it began and passed up unchanged (a
dataclass field, None meaning "derive it from the origin"): a skill's SkillError becomes
(component = skill id, code = SkillError.code, title = the declared error name); every
other failure becomes (component "btexec", code = its FailureReason number, title = the
reason's name). The table is in behavior_tree.proto (ExtendedStatus) and docs/recovery.md.
A node's on_failure.emit_extended_status writes that status (or its own, wrapping it as
context) to a blackboard key; a wrapping status is then what its ancestors carry.
"""

from __future__ import annotations

import fnmatch
from dataclasses import replace
from typing import TYPE_CHECKING

from btexec.server.conditions import ConditionError
from btexec.server.failures import Failure, reason_name
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import skill_pb2

if TYPE_CHECKING:
    from btexec.server.context import ExecutionContext

COMPONENT = "btexec"
"""The component of every status the executive itself makes."""

STATUS_TYPE = bt.ExtendedStatus.DESCRIPTOR.full_name


def _where(failure: Failure) -> str:
    name = f" '{failure.origin_name}'" if failure.origin_name else ""
    return f"tree '{failure.origin_tree}' node {failure.origin_id}{name}"


def of_failure(failure: Failure) -> bt.ExtendedStatus:
    """The status a failure carries: its own, else the one its origin's reason makes."""
    if failure.status is not None:
        return failure.status
    reason = failure.origin_reason or failure.reason
    return bt.ExtendedStatus(
        component=COMPONENT,
        code=reason,
        title=reason_name(reason),
        user_message=failure.origin_message or failure.message,
        debug_message=_where(failure),
    )


def skill_status(
    failure: Failure, skill_id: str, code: int, message: str, declared: skill_pb2.Skill | None
) -> Failure:
    """A Task's failure from a SkillError: the status names the skill and its code."""
    title = "skill error"
    if declared is not None:
        for error in declared.error_codes:
            if error.code == code:
                title = error.name
                break
    status = bt.ExtendedStatus(
        component=skill_id,
        code=code,
        title=title,
        user_message=message,
        debug_message=_where(failure),
    )
    return replace(failure, status=status)


class EmitStatus:
    """A node's on_failure.emit_extended_status, compiled."""

    __slots__ = ("key", "wrapper")

    def __init__(self, key: str, wrapper: bt.ExtendedStatus | None) -> None:
        self.key = key
        self.wrapper = wrapper

    def emit(self, ctx: ExecutionContext, failure: Failure, label: str) -> Failure:
        """Write the node's status to the key; the failure goes on with it."""
        status = of_failure(failure)
        if self.wrapper is not None:
            wrapped = bt.ExtendedStatus()
            wrapped.CopyFrom(self.wrapper)
            del wrapped.context[:]
            wrapped.context.append(status)
            if not wrapped.debug_message:
                wrapped.debug_message = f"node {label} failed: {failure.message}"
            status = wrapped
        ctx.blackboard.set_message(self.key, status)
        return replace(failure, status=status)


def emit_settings(settings: bt.FailureSettings) -> tuple[EmitStatus | None, str, str]:
    """The compiled on_failure, or the field (below on_failure) and what is wrong with it."""
    if not settings.HasField("emit_extended_status"):
        return None, "", ""
    emit = settings.emit_extended_status
    if not emit.to_blackboard_key:
        return None, "emit_extended_status.to_blackboard_key", "missing"
    wrapper = emit.extended_status if emit.HasField("extended_status") else None
    if wrapper is not None and not wrapper.component:
        return None, "emit_extended_status.extended_status.component", "missing"
    return EmitStatus(emit.to_blackboard_key, wrapper), "", ""


class StatusMatch:
    """Condition: the ExtendedStatus at a key has this component and code (empty/0: any;
    the component may be a glob)."""

    __slots__ = ("code", "component", "key")

    def __init__(self, key: str, component: str, code: int) -> None:
        self.key = key
        self.component = component
        self.code = code

    async def holds(self, ctx: ExecutionContext) -> bool:
        board = ctx.blackboard
        if self.key not in board:
            raise ConditionError(
                f"status_match: blackboard key '{self.key}' is not set (no on_failure "
                "emit_extended_status has written it yet)"
            )
        packed = board.get_any(self.key)
        status = bt.ExtendedStatus()
        if not packed.Unpack(status):
            got = packed.type_url.rsplit("/", 1)[-1]
            raise ConditionError(
                f"status_match: blackboard key '{self.key}' holds {got}, not {STATUS_TYPE}"
            )
        return matches(status, self.component, self.code)

    def describe(self) -> str:
        return f"status_match({self.key}: {self.component or '*'}, {self.code or '*'})"


def matches(status: bt.ExtendedStatus, component: str, code: int) -> bool:
    if code and status.code != code:
        return False
    if not component:
        return True
    return status.component == component or fnmatch.fnmatchcase(status.component, component)

"""Turning a failed ExecuteSkill call into the Task's failure reason and message.

A SkillError keeps its own code and message apart (SkillErrorCall), so the Task's
ExtendedStatus (extended_status.py) names them rather than the failure's sentence.
"""

from __future__ import annotations

import grpc
from btexec.server.skill_errors import SkillCallError
from btexec.v1 import behavior_tree_pb2, skill_pb2
from google.rpc import status_pb2

R = behavior_tree_pb2.FailureReason
_DETAILS_KEY = "grpc-status-details-bin"


class SkillErrorCall(SkillCallError):
    """A skill call that ended with the skill's own SkillError."""

    def __init__(self, message: str, skill_code: int, skill_message: str) -> None:
        super().__init__(R.FAILURE_REASON_SKILL_ERROR, message, skill_code)
        self.skill_message = skill_message


def call_failure(
    error: grpc.aio.AioRpcError, skill_id: str, address: str, timeout: float | None
) -> SkillCallError:
    """The SkillCallError for an ExecuteSkill call that ended with `error`."""
    code = error.code()
    skill_error = _skill_error(error) if code == grpc.StatusCode.ABORTED else None
    return failure(code, error.details() or "", skill_error, skill_id, address, timeout)


def failure(
    code: grpc.StatusCode,
    details: str,
    skill_error: skill_pb2.SkillError | None,
    skill_id: str,
    address: str,
    timeout: float | None,
) -> SkillCallError:
    """The SkillCallError for a skill call that ended with this status, however it was
    carried (a unary call's status, an ExecuteSkillCalls outcome)."""
    if code == grpc.StatusCode.ABORTED:
        if skill_error is not None:
            return SkillErrorCall(
                f"skill '{skill_id}' failed (code {skill_error.code}): {skill_error.message}",
                skill_error.code,
                skill_error.message,
            )
    elif code == grpc.StatusCode.DEADLINE_EXCEEDED:
        limit = f" after {timeout:g} s" if timeout is not None else ""
        return SkillCallError(
            R.FAILURE_REASON_TIMEOUT, f"skill '{skill_id}' timed out{limit} and was cancelled"
        )
    elif code == grpc.StatusCode.UNAVAILABLE:
        return SkillCallError(
            R.FAILURE_REASON_SKILL_UNAVAILABLE,
            f"skill server {address} for '{skill_id}' is unreachable: {details}",
        )
    elif code == grpc.StatusCode.INVALID_ARGUMENT:
        return SkillCallError(
            R.FAILURE_REASON_INVALID_PARAMETERS,
            f"skill '{skill_id}' rejected its parameters: {details}",
        )
    elif code == grpc.StatusCode.NOT_FOUND:
        return SkillCallError(
            R.FAILURE_REASON_SKILL_UNAVAILABLE,
            f"skill server {address} no longer serves '{skill_id}': {details}",
        )
    return SkillCallError(
        R.FAILURE_REASON_SKILL_ERROR, f"skill '{skill_id}' failed ({code.name}): {details}"
    )


def status_code(number: int) -> grpc.StatusCode:
    """The StatusCode of a google.rpc.Code number (UNKNOWN for one gRPC does not define)."""
    return _CODES.get(number, grpc.StatusCode.UNKNOWN)


_CODES = {code.value[0]: code for code in grpc.StatusCode}


def _skill_error(error: grpc.aio.AioRpcError) -> skill_pb2.SkillError | None:
    """The SkillError in the status details, if the skill server put one there."""
    for key, value in error.trailing_metadata() or ():
        if key != _DETAILS_KEY:
            continue
        status = status_pb2.Status.FromString(value)
        for detail in status.details:
            found = skill_pb2.SkillError()
            if detail.Unpack(found):
                return found
    return None

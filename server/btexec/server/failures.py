"""How a node's failure travels up the tree."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TypeAlias

from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1.enums import short_name

R = bt.FailureReason
Reason: TypeAlias = bt.FailureReason.ValueType
"""A failure reason: the proto enum's value type (what a message's field takes)."""
NO_REASON = R.FAILURE_REASON_UNSPECIFIED


@dataclass(frozen=True, slots=True)
class Failure:
    """A failed outcome. `origin` names the node where the failure began, so the
    operation's error can point at it however deep it was."""

    reason: Reason
    message: str
    origin_tree: str = ""
    origin_id: int = 0
    origin_name: str = ""
    origin_message: str = ""
    origin_reason: Reason = NO_REASON
    # The structured status it carries (extended_status.py); None: derived from the origin.
    status: bt.ExtendedStatus | None = None

    def passed_up(self, reason: Reason, message: str) -> Failure:
        """The same failure as seen by an ancestor: its own reason and message, same origin."""
        return replace(self, reason=reason, message=message)


def reason_name(reason: Reason) -> str:
    return short_name(R, reason)

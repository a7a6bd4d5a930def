"""Python enums for the proto's states and reasons, prefixes stripped.

``str()`` gives the bare name ("SUCCEEDED"), which is what progress lines and
error messages show; the values are the proto's own numbers.
"""

from __future__ import annotations

import enum

from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import executive_pb2
from btexec.v1.enums import OPERATION_ENDS


class _NamedInt(enum.IntEnum):
    def __str__(self) -> str:
        return self.name


class OperationState(_NamedInt):
    """btexec.v1.OperationState."""

    UNSPECIFIED = executive_pb2.OPERATION_STATE_UNSPECIFIED
    ACCEPTED = executive_pb2.OPERATION_STATE_ACCEPTED
    RUNNING = executive_pb2.OPERATION_STATE_RUNNING
    SUSPENDED = executive_pb2.OPERATION_STATE_SUSPENDED
    CANCELING = executive_pb2.OPERATION_STATE_CANCELING
    SUCCEEDED = executive_pb2.OPERATION_STATE_SUCCEEDED
    FAILED = executive_pb2.OPERATION_STATE_FAILED
    CANCELED = executive_pb2.OPERATION_STATE_CANCELED
    SUSPENDING = executive_pb2.OPERATION_STATE_SUSPENDING


class NodeState(_NamedInt):
    """btexec.v1.NodeState."""

    UNSPECIFIED = bt_pb2.NODE_STATE_UNSPECIFIED
    ACCEPTED = bt_pb2.NODE_STATE_ACCEPTED
    SELECTED = bt_pb2.NODE_STATE_SELECTED
    EVALUATING_CONDITION = bt_pb2.NODE_STATE_EVALUATING_CONDITION
    RUNNING = bt_pb2.NODE_STATE_RUNNING
    SUCCEEDED = bt_pb2.NODE_STATE_SUCCEEDED
    FAILED = bt_pb2.NODE_STATE_FAILED
    SUSPENDED = bt_pb2.NODE_STATE_SUSPENDED
    CANCELING = bt_pb2.NODE_STATE_CANCELING
    CANCELED = bt_pb2.NODE_STATE_CANCELED
    WAITING = bt_pb2.NODE_STATE_WAITING  # a Task waiting for a resource another Task holds


class FailureReason(_NamedInt):
    """btexec.v1.FailureReason."""

    UNSPECIFIED = bt_pb2.FAILURE_REASON_UNSPECIFIED
    FAILED_CONDITION = bt_pb2.FAILURE_REASON_FAILED_CONDITION
    CHILD_FAILED = bt_pb2.FAILURE_REASON_CHILD_FAILED
    SKILL_ERROR = bt_pb2.FAILURE_REASON_SKILL_ERROR
    INVALID_PARAMETERS = bt_pb2.FAILURE_REASON_INVALID_PARAMETERS
    TIMEOUT = bt_pb2.FAILURE_REASON_TIMEOUT
    SKILL_UNAVAILABLE = bt_pb2.FAILURE_REASON_SKILL_UNAVAILABLE
    EXPRESSION_ERROR = bt_pb2.FAILURE_REASON_EXPRESSION_ERROR
    FAIL_NODE = bt_pb2.FAILURE_REASON_FAIL_NODE
    RECOVERY_FAILED = bt_pb2.FAILURE_REASON_RECOVERY_FAILED
    NO_BRANCH_SELECTED = bt_pb2.FAILURE_REASON_NO_BRANCH_SELECTED
    FAILED_ON_RESUME = bt_pb2.FAILURE_REASON_FAILED_ON_RESUME
    EXECUTIVE_RESTARTED = bt_pb2.FAILURE_REASON_EXECUTIVE_RESTARTED
    RESOURCE_EXHAUSTED = bt_pb2.FAILURE_REASON_RESOURCE_EXHAUSTED
    DISABLED = bt_pb2.FAILURE_REASON_DISABLED
    RESOURCE_CONFLICT = bt_pb2.FAILURE_REASON_RESOURCE_CONFLICT


TERMINAL = frozenset(OperationState(state) for state in OPERATION_ENDS)  # btexec.v1.enums


def name_of(enum_type: type[enum.IntEnum], number: int) -> str:
    """The bare name of a proto enum number, or the number if this client does not know it."""
    try:
        return enum_type(number).name
    except ValueError:
        return str(number)

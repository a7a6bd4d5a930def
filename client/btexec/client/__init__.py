"""btexec's thin client: connect, build trees with BT, run them, read the blackboard.

from btexec.client import connect, BT
solution = connect("localhost:50051")
executive, skills = solution.executive, solution.skills
provider = skills.dio_read_input()
executive.run([provider, skills.enable_motion(clear_faults=provider.result[0])])
"""

from btexec.client import bt
from btexec.client import bt as BT
from btexec.client.blackboard import Blackboard as BlackboardClient
from btexec.client.blackboard_value import BlackboardValue, CelExpression
from btexec.client.errors import (
    BtexecError,
    ExecutionCanceled,
    ExecutionError,
    ExecutionFailed,
    ExecutiveUnavailable,
    InvalidRequest,
    NoOperation,
    NotFound,
    RequestRejected,
    Timeout,
    WrongState,
)
from btexec.client.executive import Executive
from btexec.client.operation import Operation
from btexec.client.skills import SkillCall, Skills
from btexec.client.solution import Solution, connect
from btexec.client.states import FailureReason, NodeState, OperationState

__all__ = [
    "BT",
    "BlackboardClient",
    "BlackboardValue",
    "BtexecError",
    "CelExpression",
    "ExecutionCanceled",
    "ExecutionError",
    "ExecutionFailed",
    "Executive",
    "ExecutiveUnavailable",
    "FailureReason",
    "InvalidRequest",
    "NoOperation",
    "NodeState",
    "NotFound",
    "Operation",
    "OperationState",
    "RequestRejected",
    "SkillCall",
    "Skills",
    "Solution",
    "Timeout",
    "WrongState",
    "bt",
    "connect",
]

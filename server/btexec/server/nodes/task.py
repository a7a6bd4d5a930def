"""Task: calls a skill.

Succeeds when the skill returns; its result goes to the blackboard under
return_value_name. Fails, each with its own reason, on a skill error
(SKILL_ERROR: its code and message), invalid parameters or an assignment of
the wrong type (INVALID_PARAMETERS), an assignment expression that fails
(EXPRESSION_ERROR), a timeout (TIMEOUT: the call is cancelled; the compiler
has checked it is positive and at most 30 days, so the call's deadline cannot
overflow), or an unreachable skill server (SKILL_UNAVAILABLE). Assignments are evaluated when
the Task starts and written into a copy of the parameters.

A Task whose skill declares resources reserves them after its assignments and holds them for
the whole call (resources/binding.py): it is WAITING while another Task holds one, or fails
with RESOURCE_CONFLICT in conflict_handling_mode FAIL. The timeout counts the call only.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from btexec.server.assignments import AssignmentError, ParameterPath, assign
from btexec.server.cel import CelError, Expression
from btexec.server.extended_status import skill_status
from btexec.server.failures import Failure
from btexec.server.nodes.base import RuntimeNode
from btexec.server.skill_errors import SkillCallError
from btexec.server.skill_failures import SkillErrorCall
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import skill_pb2
from google.protobuf.message import Message

if TYPE_CHECKING:
    from btexec.server.context import ExecutionContext
    from btexec.server.resources.binding import TaskEquipment

R = bt.FailureReason


async def build_parameters(
    node: RuntimeNode,
    static: Message,
    assignments: tuple[tuple[str, ParameterPath, Expression], ...],
    ctx: ExecutionContext,
) -> Message | Failure:
    """The call's parameters: `static`, or a copy with the assignments written into it, or
    the node's failure naming the assignment (shared with TreeCall: one wording)."""
    if not assignments:
        return static
    parameters = type(static)()
    parameters.CopyFrom(static)
    for text, path, expression in assignments:
        try:
            value = await expression.evaluate_async(ctx.blackboard)
        except CelError as error:
            return node.fail(
                R.FAILURE_REASON_EXPRESSION_ERROR,
                f"assignment to '{text}' from '{expression.text}': {error}",
            )
        try:
            assign(parameters, path, value)
        except AssignmentError as error:
            return node.fail(
                R.FAILURE_REASON_INVALID_PARAMETERS,
                f"assignment to '{text}' from '{expression.text}': {error}",
            )
    return parameters


class Task(RuntimeNode):
    __slots__ = ("assignments", "equipment", "parameters", "return_key", "skill_id", "timeout")

    def __init__(
        self,
        tree_id: str,
        node_id: int,
        name: str,
        skill_id: str,
        parameters: Message,
        assignments: tuple[tuple[str, ParameterPath, Expression], ...],
        return_key: str,
        timeout: float | None,
        equipment: TaskEquipment | None = None,
    ) -> None:
        super().__init__(tree_id, node_id, name)
        self.equipment = equipment  # the resources it reserves around its call, if any
        self.skill_id = skill_id
        self.parameters = parameters
        self.assignments = assignments
        self.return_key = return_key
        self.timeout = timeout

    def label(self) -> str:
        return f"{super().label()} [skill {self.skill_id}]"

    async def execute(self, ctx: ExecutionContext) -> Failure | None:
        parameters = await build_parameters(self, self.parameters, self.assignments, ctx)
        if isinstance(parameters, Failure):
            return parameters
        context = skill_pb2.SkillContext(
            operation=ctx.operation,
            tree_id=self.tree_id,
            node_id=self.node_id,
            node_name=self.name,
        )
        reservation = None
        if self.equipment is not None:
            reserved = await self.equipment.reserve(self, ctx)
            if isinstance(reserved, Failure):
                return reserved
            reservation = reserved
        try:
            result = await ctx.skills.call(self.skill_id, parameters, context, self.timeout)
        except SkillCallError as error:
            failure = self.fail(error.reason, error.message)
            if isinstance(error, SkillErrorCall):  # its status: (skill id, the skill's code)
                declared = getattr(ctx.skills.get(self.skill_id), "skill", None)
                failure = skill_status(
                    failure, self.skill_id, error.skill_code or 0, error.skill_message, declared
                )
            return failure
        finally:
            if reservation is not None:
                reservation.release()
        if self.return_key:
            ctx.blackboard.set_any(self.return_key, result, node=self)
        return None

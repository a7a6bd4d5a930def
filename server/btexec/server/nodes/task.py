"""Task: calls a skill.

Succeeds when the skill returns; its result goes to the blackboard under
return_value_name. Fails, each with its own reason, on a skill error
(SKILL_ERROR: its code and message), invalid parameters or an assignment of
the wrong type (INVALID_PARAMETERS), an assignment expression that fails
(EXPRESSION_ERROR), a timeout (TIMEOUT: the call is cancelled; the compiler
has checked it is positive and at most 30 days, so the call's deadline cannot
overflow), or an unreachable skill server (SKILL_UNAVAILABLE). Assignments are evaluated when
the Task starts and written into a copy of the parameters (nodes/call.py, shared with
TreeCall).

A Task whose skill declares resources reserves them after its assignments and holds them for
the whole call (resources/binding.py): it is WAITING while another Task holds one, or fails
with RESOURCE_CONFLICT in conflict_handling_mode FAIL. The timeout counts the call only.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from btexec.server.extended_status import skill_status
from btexec.server.failures import Failure
from btexec.server.nodes.call import Assignments, Call
from btexec.server.skill_errors import SkillCallError
from btexec.server.skill_failures import SkillErrorCall
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import skill_pb2
from google.protobuf.message import Message

if TYPE_CHECKING:
    from btexec.server.context import ExecutionContext
    from btexec.server.resources.binding import TaskEquipment

R = bt.FailureReason


class Task(Call):
    __slots__ = ("equipment", "skill_id", "timeout")

    def __init__(
        self,
        tree_id: str,
        node_id: int,
        name: str,
        skill_id: str,
        parameters: Message,
        assignments: Assignments,
        return_key: str,
        timeout: float | None,
        equipment: TaskEquipment | None = None,
    ) -> None:
        super().__init__(
            tree_id, node_id, name, f"skill {skill_id}", parameters, assignments, return_key
        )
        self.equipment = equipment  # the resources it reserves around its call, if any
        self.skill_id = skill_id
        self.timeout = timeout

    async def execute(self, ctx: ExecutionContext) -> Failure | None:
        parameters = await self.call_parameters(ctx)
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

"""What a Task and a TreeCall (a Task whose skill_id names a registered tree) share.

Both are calls: a static parameters message plus assignments, evaluated when the node starts
and written into a copy of it, so every start sees the blackboard as it is then; a failing
assignment fails the node with the same reason and wording whichever it calls. The result of
either goes to the blackboard under return_value_name (`return_key`, "" = dropped), and the
node's label names what it calls.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, TypeAlias

from btexec.server.assignments import AssignmentError, ParameterPath, assign
from btexec.server.cel import Expression
from btexec.server.failures import Failure
from btexec.server.nodes.base import RuntimeNode
from btexec.server.nodes.evaluation import evaluated
from btexec.v1 import behavior_tree_pb2 as bt
from google.protobuf.message import Message

if TYPE_CHECKING:
    from btexec.server.context import ExecutionContext

R = bt.FailureReason

Assignments: TypeAlias = tuple[tuple[str, ParameterPath, Expression], ...]
"""(the field as written, its parsed path, the expression whose value goes there)."""


class Call(RuntimeNode):
    __slots__ = ("assignments", "callee", "parameters", "return_key")

    def __init__(
        self,
        tree_id: str,
        node_id: int,
        name: str,
        callee: str,
        parameters: Message,
        assignments: Assignments,
        return_key: str,
    ) -> None:
        super().__init__(tree_id, node_id, name)
        self.callee = callee  # what it calls, for its label: "skill echo", "tree pick"
        self.parameters = parameters
        self.assignments = assignments
        self.return_key = return_key

    def label(self) -> str:
        return f"{super().label()} [{self.callee}]"

    async def call_parameters(self, ctx: ExecutionContext) -> Message | Failure:
        """The call's parameters: the static message, or a copy with the assignments written
        into it, or this node's failure naming the assignment."""
        static = self.parameters
        if not self.assignments:
            return static
        parameters = type(static)()
        parameters.CopyFrom(static)
        for text, path, expression in self.assignments:
            what = f"assignment to '{text}' from '{expression.text}'"
            value = await evaluated(self, expression, ctx.blackboard, what)
            if isinstance(value, Failure):
                return value
            try:
                assign(parameters, path, value)
            except AssignmentError as error:
                return self.fail(R.FAILURE_REASON_INVALID_PARAMETERS, f"{what}: {error}")
        return parameters

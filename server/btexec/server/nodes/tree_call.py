"""TreeCall: a Task whose skill_id names a registered tree (docs/trees.md).

It takes parameters like a skill call (the static message plus assignments, evaluated when
it starts, with the Task's own code and wording: nodes/call.py), then runs its own
copy of the tree (compiled into the operation at CreateOperation: TaskNode.called_tree) in a
blackboard scope of its own (tree_scope.py), emptied at every start (but for a restart from a
node inside it, debugging.py): the parameters are at `params` there. When the tree's root
succeeds, the signature's return_value_expression is evaluated in that scope and converted to
the Result message like an assignment; the result goes to return_value_name in the caller's
scope. The tree's failure is the Task's, its status (ExtendedStatus) carried up unchanged, so
a recovery around the call matches what failed inside.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from btexec.server.assignments import AssignmentError, message_from_cel
from btexec.server.cel import Expression
from btexec.server.failures import Failure
from btexec.server.nodes.base import RuntimeNode
from btexec.server.nodes.call import Assignments, Call
from btexec.server.nodes.evaluation import evaluated, expression_failed
from btexec.server.tree_scope import scoped_context
from btexec.v1 import behavior_tree_pb2 as bt
from google.protobuf.descriptor import Descriptor
from google.protobuf.message import Message

if TYPE_CHECKING:
    from btexec.server.context import ExecutionContext

R = bt.FailureReason
PARAMS_KEY = "params"


class TreeCall(Call):
    __slots__ = ("called_id", "result", "root", "scope")

    def __init__(
        self,
        tree_id: str,
        node_id: int,
        name: str,
        called_id: str,
        parameters: Message,
        assignments: Assignments,
        return_key: str,
        root: RuntimeNode,
        scope: str,
        result: tuple[Expression, Descriptor] | None,
    ) -> None:
        super().__init__(
            tree_id, node_id, name, f"tree {called_id}", parameters, assignments, return_key
        )
        self.called_id = called_id  # the registered tree's id
        self.root = root
        self.scope = scope  # also the called copy's tree_id
        self.result = result

    async def execute(self, ctx: ExecutionContext) -> Failure | None:
        parameters = await self.call_parameters(ctx)
        if isinstance(parameters, Failure):
            return parameters
        inner = scoped_context(ctx, self.scope)
        restarting = ctx.debugger is not None and bool(ctx.debugger.pending)
        if not restarting:  # a rerun, or a Loop's next iteration: start empty
            inner.blackboard.clear()
        # (A restart from a node inside the call keeps the scope: the nodes before that one
        # are skipped as done, and what they wrote is what the rest reads.)
        inner.blackboard.set_message(PARAMS_KEY, parameters, node=self)
        failure = await self.root.run(inner)
        if failure is not None:
            return self.child_failed(self.root, failure, f"tree '{self.called_id}' root")
        if self.result is None:
            return None
        expression, result_type = self.result
        what = f"tree '{self.called_id}' return_value_expression {expression.text!r}"
        value = await evaluated(self, expression, inner.blackboard, what)
        if isinstance(value, Failure):
            return value
        try:
            message = message_from_cel(result_type, value, "result")
        except AssignmentError as error:
            return expression_failed(self, what, error)
        if self.return_key:
            ctx.blackboard.set_message(self.return_key, message, node=self)
        return None

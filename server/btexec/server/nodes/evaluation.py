"""A node's CEL expression evaluated: its value, or the node's own failure.

Every node that evaluates an expression of its tree (an assignment, a for-each generator, a
called tree's return_value_expression) fails the same way when it cannot: EXPRESSION_ERROR,
the message naming the expression (`what`) and then why. That wording is defined here once.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from btexec.server.cel import CelError, Expression
from btexec.server.failures import Failure
from btexec.v1 import behavior_tree_pb2 as bt

if TYPE_CHECKING:
    from btexec.server.nodes.base import RuntimeNode

R = bt.FailureReason


def expression_failed(node: RuntimeNode, what: str, error: Exception | str) -> Failure:
    """`node` fails on its expression `what` ("for_each generator 'xs'"): `error` says why."""
    return node.fail(R.FAILURE_REASON_EXPRESSION_ERROR, f"{what}: {error}")


async def evaluated(
    node: RuntimeNode, expression: Expression, board: Mapping[str, Any], what: str
) -> Any:
    """The expression's value over `board`, or (a CelError) `node`'s failure: a Failure is
    never a CEL value, so the caller tells them apart with isinstance."""
    try:
        return await expression.evaluate_async(board)
    except CelError as error:
        return expression_failed(node, what, error)

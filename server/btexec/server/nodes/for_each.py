"""A for-each Loop: runs `do` once per item of a list (LoopNode.for_each).

The list is made when the Loop starts, every time it starts (a rerun, or an enclosing
Loop's next iteration, sees new data): a CEL generator that must evaluate to a list, or a
fixed list of messages. Before each iteration the item goes to the value key unpacked (a
converted message goes back to its own type, so `item.pose.x` reads it) and the counter
is its 0-based index. An empty list runs nothing and succeeds; a failing iteration fails
the Loop (a body that handles its failures, e.g. a Fallback, keeps it going). Writing the
counter from outside moves the loop, as for a while Loop; an index outside the list ends
it. Counter and value key are removed when the Loop ends.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from btexec.server.cel import Expression
from btexec.server.cel_values import ConversionError, cel_type_name
from btexec.server.failures import Failure
from btexec.server.nodes.base import RuntimeNode
from btexec.server.nodes.counter import Counter, first_count
from btexec.server.nodes.evaluation import evaluated
from btexec.server.nodes.repeats import CountedLoop, repeat_failed
from btexec.skills.quoting import quote
from btexec.v1 import behavior_tree_pb2 as bt
from google.protobuf import any_pb2

if TYPE_CHECKING:
    from btexec.server.context import ExecutionContext

R = bt.FailureReason


class ForEachLoop(CountedLoop):
    __slots__ = ("generator", "protos", "value_key")

    def __init__(
        self,
        tree_id: str,
        node_id: int,
        name: str,
        do: RuntimeNode,
        generator: Expression | None,
        protos: tuple[any_pb2.Any, ...],
        value_key: str,
        counter_key: str,
    ) -> None:
        super().__init__(tree_id, node_id, name, do, counter_key)
        self.generator = generator
        self.protos = protos
        self.value_key = value_key

    async def _items(self, ctx: ExecutionContext) -> list[Any] | Failure:
        if self.generator is None:
            return list(self.protos)
        what = f"for_each generator {quote(self.generator.text)}"
        value = await evaluated(self, self.generator, ctx.blackboard, what)
        if isinstance(value, Failure):
            return value
        if not isinstance(value, list):
            return self.fail(
                R.FAILURE_REASON_EXPRESSION_ERROR,
                f"{what} is {cel_type_name(value)}, not a list",
            )
        return list(value)

    async def execute(self, ctx: ExecutionContext) -> Failure | None:
        items = await self._items(ctx)
        if isinstance(items, Failure):
            return items
        board = ctx.blackboard
        try:
            with Counter(board, self.counter_key, self, first_count(ctx, self)) as counter:
                while True:
                    index = counter.read()
                    if not 0 <= index < len(items):
                        return None
                    item = items[index]
                    try:
                        if isinstance(item, any_pb2.Any):
                            board.set_any(self.value_key, item, node=self)
                        else:
                            board.set_cel(self.value_key, item, node=self)
                    except (ConversionError, TypeError, ValueError) as error:
                        return self.fail(
                            R.FAILURE_REASON_EXPRESSION_ERROR,
                            f"for_each item {index} cannot be stored at '{self.value_key}': "
                            f"{error}",
                        )
                    failure = await self.do.run(ctx)
                    if failure is not None:
                        return repeat_failed(self, self.do, failure, f"item {index}:")
                    counter.advance()
        finally:
            board.remove(self.value_key, node=self)

"""The 0-based counter a Retry or Loop (while or for-each) keeps on the blackboard.

One definition of the rules the three share: the counter is 0 when the node starts, it is
on the blackboard only while the node runs (removed when it ends, however it ends), and a
value written from outside moves the node on, so the node reads it back before using it.
With no counter key the count is kept here alone: no blackboard write, no event.

A restart from a node inside one (debugging.py) starts it at the count its last execution
had reached instead of 0 (`first_count`): set before the node reads it, so a while
condition, max_times, a for-each's item and the failure message all see the iteration
that is run again, with a counter key or without.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from types import TracebackType

    from btexec.server.blackboard import Blackboard
    from btexec.server.context import ExecutionContext
    from btexec.server.nodes.base import RuntimeNode


def first_count(ctx: ExecutionContext, node: RuntimeNode) -> int:
    """The count `node` starts from: 0, or where a restart from a node inside it continues
    (Debugger.restored_count). A plain run pays one attribute test."""
    debugger = ctx.debugger
    return 0 if debugger is None else debugger.restored_count(node, ctx.execution)


class Counter:
    """`with Counter(board, key, node, first_count(ctx, node)) as counter:` for the node's
    run."""

    __slots__ = ("_board", "_key", "_node", "_start", "value")

    def __init__(self, board: Blackboard, key: str, node: RuntimeNode, start: int = 0) -> None:
        self._board = board
        self._key = key
        self._node = node
        self._start = start
        self.value = 0

    def __enter__(self) -> Counter:
        self.write(self._start)
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if self._key:
            self._board.remove(self._key, node=self._node)

    def read(self) -> int:
        """The count, as the blackboard holds it now (written from outside, perhaps)."""
        if self._key:
            self.value = self._board.get_int(self._key, self.value)
        return self.value

    def write(self, value: int) -> None:
        self.value = value
        if self._key:
            self._board.set_counter(self._key, value, node=self._node)

    def advance(self) -> None:
        """One more: the count read back, plus one, written."""
        self.write(self.read() + 1)

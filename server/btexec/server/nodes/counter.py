"""The 0-based counter a Retry or Loop (while or for-each) keeps on the blackboard.

One definition of the rules the three share: the counter is 0 when the node starts, it is
on the blackboard only while the node runs (removed when it ends, however it ends), and a
value written from outside moves the node on, so the node reads it back before using it.
With no counter key the count is kept here alone: no blackboard write, no event.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from types import TracebackType

    from btexec.server.blackboard import Blackboard
    from btexec.server.nodes.base import RuntimeNode


class Counter:
    """`with Counter(board, key, node) as counter:` for the node's run."""

    __slots__ = ("_board", "_key", "_node", "value")

    def __init__(self, board: Blackboard, key: str, node: RuntimeNode) -> None:
        self._board = board
        self._key = key
        self._node = node
        self.value = 0

    def __enter__(self) -> Counter:
        self.write(0)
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

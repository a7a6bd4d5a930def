"""What a node kind's builder gets from the compiler: the seam between compiler.py and nodes/.

Each node kind turns its proto message into its runtime node, with its own checks, in its own
module (nodes/composites.py, choices.py, repeats.py, leaves.py, subtree.py), and registers in
the one table nodes/kinds.py; the compiler looks the kind up there, so adding a kind touches
its module, that table, the proto and the client builder. A builder sees only a `Site`: where
the node is (its field path, for errors) and the compiler's services (children, conditions,
counters, subtrees, and the three kinds the compiler still builds itself: task, data and
for-each, which need its skill, type and resource knowledge). BehaviorTree.CPP's factory
and py_trees' per-behaviour setup are the models.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager
from typing import TYPE_CHECKING, Protocol

from btexec.v1 import behavior_tree_pb2 as bt

if TYPE_CHECKING:
    from btexec.server import conditions as cond
    from btexec.server.nodes.base import RuntimeNode


class TreeError(ValueError):
    """A tree that cannot run; `str()` names the path and the problem."""

    def __init__(self, path: str, message: str) -> None:
        super().__init__(f"{path}: {message}")
        self.path = path
        self.message = message


class Site(Protocol):
    """One node being built: `here` is its kind's path ("root.sequence.children[2].retry"),
    `args` (tree_id, node id, name) what every RuntimeNode takes first."""

    @property
    def here(self) -> str: ...

    @property
    def args(self) -> tuple[str, int, str]: ...

    def child(self, message: bt.Node, path: str) -> RuntimeNode:
        """Build a child node (one level deeper) found at `path`."""

    def condition(self, message: bt.Condition, path: str) -> cond.Condition:
        """Compile a condition owned by this node."""

    def counter(self, key: str, path: str) -> AbstractContextManager[None]:
        """While the body builds, `key` is this node's counter (refused if an enclosing
        Loop or Retry already counts with it)."""

    def subtree(self, tree: bt.BehaviorTree, path: str) -> RuntimeNode:
        """Build an inline tree, its id made unique under this node."""

    def task(self, message: bt.TaskNode) -> RuntimeNode: ...

    def data(self, message: bt.DataNode) -> RuntimeNode: ...

    def for_each(self, message: bt.LoopNode) -> RuntimeNode: ...


Builder = Callable[[bt.Node, Site], "RuntimeNode"]
"""A node kind's construction: the node's message (its kind set) -> its runtime node."""

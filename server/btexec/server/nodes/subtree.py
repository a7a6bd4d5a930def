"""SubTree: runs a tree as a child; its outcome is the subtree's root outcome.
The subtree's nodes have their own tree_id and node-id space."""

from __future__ import annotations

from typing import TYPE_CHECKING

from btexec.server.failures import Failure
from btexec.server.nodes.base import RuntimeNode
from btexec.server.nodes.building import Site, TreeError
from btexec.v1 import behavior_tree_pb2 as bt

if TYPE_CHECKING:
    from btexec.server.context import ExecutionContext


class SubTree(RuntimeNode):
    __slots__ = ("root", "subtree_id")

    def __init__(
        self, tree_id: str, node_id: int, name: str, root: RuntimeNode, subtree_id: str
    ) -> None:
        super().__init__(tree_id, node_id, name)
        self.root = root
        self.subtree_id = subtree_id

    async def execute(self, ctx: ExecutionContext) -> Failure | None:
        failure = await self.root.run(ctx)
        return None if failure is None else self.child_failed(self.root, failure, "subtree root")


def build_sub_tree(node: bt.Node, site: Site) -> RuntimeNode:
    if not node.sub_tree.HasField("tree"):
        raise TreeError(f"{site.here}.tree", "missing: a SubTree needs a tree")
    sub = node.sub_tree.tree
    return SubTree(*site.args, site.subtree(sub, f"{site.here}.tree"), sub.tree_id)

"""BehaviorTree (a name, a tree id, a root) and SubTree, which runs one as a child.

A tree is its own node-id space: its nodes are numbered when its proto is
built, and every tree in one build gets a distinct tree_id.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Self, TypeAlias

from btexec.client.depth import check_request, decodable
from btexec.client.ids import Build, assign_node_ids, check_tree_id
from btexec.client.nodes import Node, as_node
from btexec.client.skills import SkillCall, Skills
from btexec.v1 import behavior_tree_pb2 as bt_pb2


class BehaviorTree:
    """A tree to run or to use as a SubTree or a SubTreeCondition.

    ``tree_id`` is generated per build when unset (so a tree may be reused); a
    fixed one can appear only once in an operation.
    """

    def __init__(
        self, name: str | None = None, root: object = None, *, tree_id: str | None = None
    ) -> None:
        if name is not None and not isinstance(name, str):
            raise TypeError(f"a tree name is a str, not {type(name).__name__}")
        self.name = name
        self.tree_id = None if tree_id is None else check_tree_id(tree_id)
        self.root: Node | None = None
        if root is not None:
            self.set_root(root)

    def set_root(self, root: object) -> Self:
        self.root = _root_node(root, f"{self.label} root")
        return self

    @property
    def label(self) -> str:
        return f"BehaviorTree {self.name!r}" if self.name else "BehaviorTree"

    def proto(self) -> bt_pb2.BehaviorTree:
        """The tree as a btexec.v1.BehaviorTree with every node id given; InvalidRequest when
        it is deeper than any executive accepts (btexec.client.depth)."""
        with decodable(self.label):
            message = self.build(Build())
        check_request(message, self.label)
        return message

    def build(self, build: Build) -> bt_pb2.BehaviorTree:
        if self.root is None:
            raise ValueError(f"{self.label} has no root; give it with set_root(...)")
        build.enter(self, self.label)
        try:
            message = bt_pb2.BehaviorTree(name=self.name or "", tree_id=build.tree_id(self.tree_id))
            message.root.CopyFrom(self.root.build(build))
        finally:
            build.leave()
        assign_node_ids(message.root, f"tree {message.tree_id} ({self.label})")
        return message

    def save(self, path: str | os.PathLike[str], skills: Skills | None = None) -> Path:
        """Writes the tree as protobuf JSON (.json) or text format (.txtpb); pass the catalog
        (solution.skills) so skill parameters are written as readable messages."""
        from btexec.client.tree_files import save_tree

        return save_tree(self, path, skills.descriptor_pool() if skills is not None else None)

    def __repr__(self) -> str:
        return f"<{self.label}: {self.root!r}>"


TreeLike: TypeAlias = BehaviorTree | Node | SkillCall | bt_pb2.BehaviorCall | list[object]


def _root_node(value: object, where: str) -> Node:
    if isinstance(value, list | tuple):
        from btexec.client.flow import Sequence  # flow.py sits above nodes.py, like this

        return Sequence([_root_node(item, where) for item in value])
    return as_node(value, where)


def as_tree(value: object, where: str = "tree") -> BehaviorTree:
    """A BehaviorTree as given, or one around a node, a skill instance or a list."""
    if isinstance(value, BehaviorTree):
        return value
    if isinstance(value, Node | SkillCall | bt_pb2.BehaviorCall | list | tuple):
        root = _root_node(value, where)
        return BehaviorTree(root.name, root)
    raise TypeError(
        f"{where}: expected a BehaviorTree, a node, a skill instance or a list, not "
        f"{type(value).__name__}"
    )


class SubTree(Node):
    """Runs a tree as a child and takes its outcome; the tree is its own id space.

    Takes a BehaviorTree, or a root node (with ``name`` for the tree).
    """

    def __init__(
        self,
        behavior_tree: object = None,
        name: str | None = None,
        *,
        node_id: int | None = None,
    ) -> None:
        super().__init__(name, node_id=node_id)
        self.behavior_tree: BehaviorTree | None = None
        if behavior_tree is not None:
            self.set_behavior_tree(behavior_tree)

    def set_behavior_tree(self, behavior_tree: object) -> Self:
        if isinstance(behavior_tree, BehaviorTree):
            self.behavior_tree = behavior_tree
        else:
            root = _root_node(behavior_tree, f"{self.label} behavior_tree")
            self.behavior_tree = BehaviorTree(self.name or root.name, root)
        return self

    def _fill(self, message: bt_pb2.Node, build: Build) -> None:
        if self.behavior_tree is None:
            raise ValueError(f"{self.label} has no tree; give it with set_behavior_tree(...)")
        message.sub_tree.tree.CopyFrom(self.behavior_tree.build(build))

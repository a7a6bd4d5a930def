"""The descriptor pool the example trees (examples/trees) are read with.

The example skills' messages (basic and robot), and those of every registered-tree example
(a tree with a signature: its Parameters and Result, as the executive builds them), so a
tree that calls a registered tree reads too.
"""

from __future__ import annotations

import json
from pathlib import Path

from btexec.client import tree_files
from btexec.examples.v1 import basic_pb2, robot_pb2
from btexec.server import tree_registry
from google.protobuf import descriptor_pb2, descriptor_pool
from google.protobuf.descriptor import Descriptor

from tests.support.processes import REPO

TREES = REPO / "examples" / "trees"


def examples_pool(trees: Path = TREES) -> descriptor_pool.DescriptorPool:
    """A pool holding every message type the example trees under `trees` name."""
    files = descriptor_pb2.FileDescriptorSet()
    for module in (basic_pb2, robot_pb2):
        module.DESCRIPTOR.CopyToProto(files.file.add())
    skills = tree_files.descriptor_pool_for([files])

    def lookup(name: str) -> Descriptor | None:
        try:
            return skills.FindMessageTypeByName(name)
        except KeyError:
            return None

    sets = [files]
    for path in sorted(trees.rglob("*.json")):
        if "signature" in json.loads(path.read_text()):
            tree = tree_files.load_tree(path, skills)
            sets.append(tree_registry.build(tree, lookup).skill.file_descriptor_set)
    return tree_files.descriptor_pool_for(sets)

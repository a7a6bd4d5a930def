"""The node-kind table (nodes/kinds.py) is the proto's Node.kind oneof, kind for kind.

A kind added to behavior_tree.proto without a builder would reach the compiler's look-up as
a KeyError (an internal error, not the INVALID_ARGUMENT a bad tree gets); a builder left for
a kind the proto dropped is dead code. Both fail here first.
"""

from __future__ import annotations

from btexec.server.nodes.kinds import KINDS
from btexec.v1 import behavior_tree_pb2 as bt


def test_every_node_kind_has_exactly_one_builder() -> None:
    kinds = {f.name for f in bt.Node.DESCRIPTOR.oneofs_by_name["kind"].fields}
    assert set(KINDS) == kinds


def test_each_builder_lives_with_its_kind_in_nodes() -> None:
    for kind, builder in KINDS.items():
        module = builder.__module__
        assert module.startswith("btexec.server.nodes."), (kind, module)
        if builder.__name__ != "<lambda>":  # task and data: the compiler's, via the Site
            assert builder.__name__ == f"build_{kind}", (kind, builder.__name__)

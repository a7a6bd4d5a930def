"""The node-kind table: each `Node.kind` oneof field -> the builder its module defines.

The compiler checks what every node shares (id, depth, count, decorators) and looks the
kind up here; the kind's own checks and construction live with its semantics. A new kind:
its message in behavior_tree.proto, its module here in nodes/ with a `build_<kind>`, a row
below, and the client's builder (client/btexec/client/flow.py or nodes.py). The test
tests/server/test_node_kinds.py keeps this table and the proto's oneof the same.
"""

from __future__ import annotations

from btexec.server.nodes.building import Builder
from btexec.server.nodes.choices import build_branch, build_fallback, build_selector
from btexec.server.nodes.composites import build_parallel, build_sequence
from btexec.server.nodes.leaves import build_debug, build_fail
from btexec.server.nodes.repeats import build_loop, build_retry
from btexec.server.nodes.subtree import build_sub_tree

KINDS: dict[str, Builder] = {
    "task": lambda node, site: site.task(node.task),  # compiler.py: skills, types, resources
    "sequence": build_sequence,
    "parallel": build_parallel,
    "selector": build_selector,
    "fallback": build_fallback,
    "retry": build_retry,
    "loop": build_loop,
    "branch": build_branch,
    "data": lambda node, site: site.data(node.data),  # compiler.py: the value's type
    "fail": build_fail,
    "sub_tree": build_sub_tree,
    "debug": build_debug,
}

"""`btexec serve` accepts trees of at most 50,000 nodes by default (--max-nodes).

Create, Start and Get of a tree parse, copy or serialize it in single C calls on the event
loop: at 100,000 nodes each held the loop 60-95 ms on this 2-core machine, past DESIGN's
50 ms (bench/large_tree_calls.py); at 50,000 up to ~40 ms.
"""

from __future__ import annotations

from btexec.server.cli import _config, build_parser
from btexec.server.compiler import Limits


def test_serve_accepts_50000_nodes_by_default_and_the_flag_raises_it() -> None:
    parser = build_parser()
    default = parser.parse_args(["serve"])
    assert default.max_nodes == Limits().max_nodes == 50_000
    assert _config(default).limits.max_nodes == 50_000
    raised = parser.parse_args(["serve", "--max-nodes", "100000"])
    assert _config(raised).limits.max_nodes == 100_000

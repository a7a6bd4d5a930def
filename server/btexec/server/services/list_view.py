"""What ListOperations says of each operation's tree: its name and id, not its nodes.

A page lists up to 1,000 operations; with their whole trees (100,000 nodes, 1.6 MB each,
rendered with live node states) one page held the event loop for over a second and was
larger than any client receives by default. `btexec ops` and other lists need only the
tree's name; GetOperation returns the whole tree with every node's state.
"""

from __future__ import annotations

import dataclasses

from btexec.server.store.base import OperationRecord
from btexec.v1 import behavior_tree_pb2 as bt


def listed(record: OperationRecord) -> OperationRecord:
    """A copy of the record with its tree reduced to name and tree_id. A record read from
    the file parses its tree here (about 17 ms for 100,000 nodes): call it off the loop."""
    tree = bt.BehaviorTree(name=record.tree.name, tree_id=record.tree.tree_id)
    values = {f.name: getattr(record, f.name) for f in dataclasses.fields(OperationRecord)}
    return OperationRecord(**{**values, "tree": tree})

"""The BT namespace: every tree builder and condition, as in the reference library.

``from btexec.client import BT`` then ``BT.Sequence([...])``, ``BT.Retry(max_tries=3,
child=...)``, ``BT.Blackboard("x.score > 0.75")``, ``node.set_decorators(BT.Decorators(...))``.
"""

import os

from btexec.client.blackboard_value import BlackboardValue, CelExpression
from btexec.client.conditions import (
    AllOf,
    AnyOf,
    Blackboard,
    Condition,
    Not,
    SubTreeCondition,
)
from btexec.client.debugging import (
    BreakpointType,
    DisabledResultState,
    NodeExecutionMode,
    ResumeMode,
)
from btexec.client.extended_status import ExtendedStatusMatch
from btexec.client.flow import Branch, Fallback, Loop, Parallel, Retry, Selector, Sequence
from btexec.client.nodes import Data, Debug, Decorators, Fail, Node, Task
from btexec.client.skills import Skills
from btexec.client.tree import BehaviorTree, SubTree
from btexec.v1 import behavior_tree_pb2 as bt_pb2


def load(path: str | os.PathLike[str], skills: Skills | None = None) -> bt_pb2.BehaviorTree:
    """A tree from a .json (protobuf JSON) or .txtpb (text format) file, ready for
    executive.run; pass the catalog (solution.skills) to read skill parameters."""
    from btexec.client.tree_files import load_tree

    return load_tree(path, skills.descriptor_pool() if skills is not None else None)


__all__ = [
    "AllOf",
    "AnyOf",
    "BehaviorTree",
    "Blackboard",
    "BlackboardValue",
    "Branch",
    "BreakpointType",
    "CelExpression",
    "Condition",
    "Data",
    "Debug",
    "Decorators",
    "DisabledResultState",
    "ExtendedStatusMatch",
    "Fail",
    "Fallback",
    "Loop",
    "Node",
    "NodeExecutionMode",
    "Not",
    "Parallel",
    "ResumeMode",
    "Retry",
    "Selector",
    "Sequence",
    "SubTree",
    "SubTreeCondition",
    "Task",
    "load",
]

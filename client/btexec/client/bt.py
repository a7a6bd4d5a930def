"""The BT namespace: every tree builder and condition, as in the reference library.

``from btexec.client import BT`` then ``BT.Sequence([...])``, ``BT.Retry(max_tries=3,
child=...)``, ``BT.Blackboard("x.score > 0.75")``, ``node.set_decorators(BT.Decorators(...))``.
"""

from btexec.client.blackboard_value import BlackboardValue, CelExpression
from btexec.client.conditions import (
    AllOf,
    AnyOf,
    Blackboard,
    Condition,
    Not,
    SubTreeCondition,
)
from btexec.client.flow import Branch, Fallback, Loop, Parallel, Retry, Selector, Sequence
from btexec.client.nodes import Data, Debug, Decorators, Fail, Node, Task
from btexec.client.tree import BehaviorTree, SubTree

__all__ = [
    "AllOf",
    "AnyOf",
    "BehaviorTree",
    "Blackboard",
    "BlackboardValue",
    "Branch",
    "CelExpression",
    "Condition",
    "Data",
    "Debug",
    "Decorators",
    "Fail",
    "Fallback",
    "Loop",
    "Node",
    "Not",
    "Parallel",
    "Retry",
    "Selector",
    "Sequence",
    "SubTree",
    "SubTreeCondition",
    "Task",
]

"""A name for a tree built in Python that was given none: its root's kind and where it was
run from ("Sequence from pick.py:12").

Tree files carry their name; a tree built in a notebook often does not, and then every list
of operations (`btexec ops`, the web view) showed an empty TREE column. The call site is the
first frame outside this package, so it names the user's line, not the client's.
"""

from __future__ import annotations

import os
import sys
from types import FrameType

from btexec.v1 import behavior_tree_pb2 as bt_pb2

PACKAGE = "btexec.client"


def caller() -> str:
    """'file.py:LINE' of the first frame outside btexec.client ('' when there is none)."""
    frame: FrameType | None = sys._getframe(1)
    while frame is not None:
        module = str(frame.f_globals.get("__name__", ""))
        if module != PACKAGE and not module.startswith(PACKAGE + "."):
            return f"{os.path.basename(frame.f_code.co_filename)}:{frame.f_lineno}"
        frame = frame.f_back
    return ""


def named(message: bt_pb2.BehaviorTree) -> bt_pb2.BehaviorTree:
    """`message` itself when it has a name (or its root does); else a named copy."""
    if message.name:
        return message
    copy = bt_pb2.BehaviorTree()
    copy.CopyFrom(message)
    kind = (message.root.WhichOneof("kind") or "tree").replace("_", " ")
    label = message.root.name or kind[:1].upper() + kind[1:]
    where = caller()
    copy.name = f"{label} from {where}" if where and not message.root.name else label
    return copy

"""A skill server with the cases examples/skills/basic.py does not show: a sync skill that
polls for cancellation, a skill reporting its context, declared defaults, broken skills.

    .venv/bin/python tests/skills/extra_skills.py --listen 127.0.0.1:0
"""

from __future__ import annotations

import time

from btexec.skills import SkillContext, main, skill
from google.protobuf import empty_pb2, struct_pb2, wrappers_pb2


@skill(parameters=wrappers_pb2.DoubleValue, returns=wrappers_pb2.DoubleValue)
def sync_wait(params: wrappers_pb2.DoubleValue, context: SkillContext) -> wrappers_pb2.DoubleValue:
    """Waits in its thread, polling for cancellation; returns the time waited."""
    start = time.monotonic()
    while time.monotonic() - start < params.value and not context.cancelled.is_set():
        time.sleep(0.005)
    return wrappers_pb2.DoubleValue(value=time.monotonic() - start)


@skill(returns=struct_pb2.Struct)
async def show_context(params: empty_pb2.Empty, context: SkillContext) -> struct_pb2.Struct:
    """Returns its context as a Struct (deadline as an ISO string, "" when unset)."""
    shown = struct_pb2.Struct()
    shown.update(
        {
            "operation": context.operation,
            "tree_id": context.tree_id,
            "node_id": context.node_id,
            "node_name": context.node_name,
            "world_address": context.world_address,
            "deadline": context.deadline.isoformat() if context.deadline else "",
        }
    )
    return shown


@skill(
    parameters=wrappers_pb2.StringValue,
    returns=wrappers_pb2.StringValue,
    defaults=wrappers_pb2.StringValue(value="hello"),
)
async def with_defaults(
    params: wrappers_pb2.StringValue, context: SkillContext
) -> wrappers_pb2.StringValue:
    """Returns its parameter; called without parameters it gets the declared default."""
    return params


@skill
async def returns_none(params: empty_pb2.Empty, context: SkillContext) -> None:
    """Returns None, which means an empty Empty."""


@skill(returns=wrappers_pb2.StringValue)
async def wrong_return(params: empty_pb2.Empty, context: SkillContext) -> empty_pb2.Empty:
    """Returns an Empty although it declares StringValue."""
    return empty_pb2.Empty()


@skill
def crash(params: empty_pb2.Empty, context: SkillContext) -> None:
    """Raises an unexpected error."""
    raise ZeroDivisionError("division by zero in crash")


if __name__ == "__main__":
    main([sync_wait, show_context, with_defaults, returns_none, wrong_return, crash])

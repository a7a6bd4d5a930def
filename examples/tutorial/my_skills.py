"""A skill server of your own (docs/skills.md): three small skills, served by `main`.

    .venv/bin/python examples/tutorial/my_skills.py --listen 127.0.0.1:50060

greet shows parameters, results and a declared error code; wait shows cancellation;
where_is reads the world the executive names in the call.
"""

from __future__ import annotations

from btexec.examples.v1 import basic_pb2
from btexec.skills import ErrorCode, SkillContext, main, skill
from btexec.skills.world_client import world_for

NO_NAME = ErrorCode(3001, "NO_NAME", "greet needs a name to greet; pass text=...")


@skill(parameters=basic_pb2.EchoParams, returns=basic_pb2.EchoResult, errors=[NO_NAME])
async def greet(params: basic_pb2.EchoParams, context: SkillContext) -> basic_pb2.EchoResult:
    """Greets params.text, params.number times (at least once)."""
    if not params.text:
        raise NO_NAME("no name given")
    times = max(int(params.number), 1)
    return basic_pb2.EchoResult(text=" ".join([f"hello, {params.text}!"] * times))


@skill(parameters=basic_pb2.SleepParams, returns=basic_pb2.SleepResult)
async def wait(params: basic_pb2.SleepParams, context: SkillContext) -> basic_pb2.SleepResult:
    """Waits params.seconds; a cancelled call stops at once."""
    await context.sleep(params.seconds)  # raises CancelledError when the call is cancelled
    return basic_pb2.SleepResult(slept_seconds=params.seconds)


@skill(parameters=basic_pb2.EstimatePoseParams, returns=basic_pb2.EstimatePoseResult)
async def where_is(
    params: basic_pb2.EstimatePoseParams, context: SkillContext
) -> basic_pb2.EstimatePoseResult:
    """Where an object of the world is, exactly (the world's truth, not a camera's guess)."""
    found = await world_for(context).get_object(params.object, timeout=10)
    pose = basic_pb2.Pose(x=found.pose.x, y=found.pose.y, z=found.pose.z)
    return basic_pb2.EstimatePoseResult(object=found.name, pose=pose, score=1.0)


if __name__ == "__main__":
    main([greet, wait, where_is])

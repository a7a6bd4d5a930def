"""The example skill server: small skills for trying and testing the executive.

.venv/bin/python examples/skills/basic.py --listen 127.0.0.1:50052 [--seed 0]
"""

from __future__ import annotations

import argparse
import random
import time
from collections import Counter

from btexec.examples.v1 import basic_pb2
from btexec.skills import SkillContext, SkillError, main, skill
from google.protobuf import empty_pb2, struct_pb2

DIO_DEFAULT_INPUTS = (True, False, True, False)

_attempts: Counter[str] = Counter()
_seed = 0


@skill
async def noop(params: empty_pb2.Empty, context: SkillContext) -> empty_pb2.Empty:
    """Does nothing and succeeds at once."""
    return empty_pb2.Empty()


@skill(parameters=basic_pb2.EchoParams, returns=basic_pb2.EchoResult)
async def echo(params: basic_pb2.EchoParams, context: SkillContext) -> basic_pb2.EchoResult:
    """Returns its parameters unchanged."""
    return basic_pb2.EchoResult(
        text=params.text, number=params.number, flag=params.flag, values=params.values
    )


@skill(parameters=basic_pb2.SleepParams, returns=basic_pb2.SleepResult)
async def sleep(params: basic_pb2.SleepParams, context: SkillContext) -> basic_pb2.SleepResult:
    """Sleeps for `seconds`; stops at once when the call is cancelled."""
    if params.seconds < 0:
        raise SkillError(f"seconds must be >= 0, got {params.seconds}", code=2)
    start = time.monotonic()
    await context.sleep(params.seconds)
    return basic_pb2.SleepResult(slept_seconds=time.monotonic() - start)


@skill(parameters=basic_pb2.FailParams)
async def fail(params: basic_pb2.FailParams, context: SkillContext) -> empty_pb2.Empty:
    """Always fails with the given message and code."""
    raise SkillError(params.message or "fail always fails", code=params.code)


@skill(parameters=basic_pb2.FailNTimesParams, returns=basic_pb2.FailNTimesResult)
async def fail_n_times(
    params: basic_pb2.FailNTimesParams, context: SkillContext
) -> basic_pb2.FailNTimesResult:
    """Fails the first `n` calls for `tag` (counted in this process), then succeeds."""
    _attempts[params.tag] += 1
    attempt = _attempts[params.tag]
    if attempt <= params.n:
        raise SkillError(f"attempt {attempt} of {params.n} failing for tag '{params.tag}'")
    return basic_pb2.FailNTimesResult(attempt=attempt)


@skill(parameters=basic_pb2.DioReadInputParams, returns=struct_pb2.ListValue)
def dio_read_input(
    params: basic_pb2.DioReadInputParams, context: SkillContext
) -> struct_pb2.ListValue:
    """Reads the digital inputs of a simulated device, as booleans (result[0] is input 0)."""
    inputs = struct_pb2.ListValue()
    inputs.extend(params.values or DIO_DEFAULT_INPUTS)
    return inputs


@skill(parameters=basic_pb2.EnableMotionParams, returns=basic_pb2.EnableMotionResult)
def enable_motion(
    params: basic_pb2.EnableMotionParams, context: SkillContext
) -> basic_pb2.EnableMotionResult:
    """Enables the simulated drives, clearing faults first if asked."""
    return basic_pb2.EnableMotionResult(enabled=True, faults_cleared=params.clear_faults)


@skill(parameters=basic_pb2.EstimatePoseParams, returns=basic_pb2.EstimatePoseResult)
async def estimate_pose(
    params: basic_pb2.EstimatePoseParams, context: SkillContext
) -> basic_pb2.EstimatePoseResult:
    """Estimates an object's pose and a score.

    Until the world exists the pose and score are drawn from a random source seeded with
    (--seed, object): the same object always gets the same estimate for a seed.
    """
    rng = random.Random(f"{_seed}/{params.object}")
    pose = basic_pb2.Pose(x=rng.uniform(-0.3, 0.3), y=rng.uniform(-0.3, 0.3), z=rng.uniform(0, 0.2))
    return basic_pb2.EstimatePoseResult(
        object=params.object, pose=pose, score=rng.uniform(0.5, 1.0)
    )


SKILLS = [noop, echo, sleep, fail, fail_n_times, dio_read_input, enable_motion, estimate_pose]


def _configure(args: argparse.Namespace) -> None:
    global _seed
    _seed = args.seed


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0, help="seed of estimate_pose (default 0)")
    main(SKILLS, parser=parser, configure=_configure)

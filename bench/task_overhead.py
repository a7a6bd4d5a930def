"""Benchmark 1: per-Task overhead against a raw unary gRPC round trip.

Starts a real skill server (examples/skills/basic.py) and a real executive,
each in its own process. From this process it measures (a) the median raw
unary ExecuteSkill(noop) round trip to the skill server and (b) a Sequence of
500 Tasks calling noop, run through the client: wall time per Task. Both are
medians over repeats, measured in the same run.

    .venv/bin/python bench/task_overhead.py [--tasks 500] [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import grpc
from google.protobuf import any_pb2, empty_pb2

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from btexec.client import BT, connect
from btexec.v1 import skill_pb2, skill_pb2_grpc

from bench import results
from tests.support.processes import executive_argv, skill_server_argv, started

TARGET = 1.3


def raw_round_trip_ms(address: str, calls: int) -> float:
    with grpc.insecure_channel(address) as channel:
        stub = skill_pb2_grpc.SkillServiceStub(channel)
        parameters = any_pb2.Any()
        parameters.Pack(empty_pb2.Empty())
        request = skill_pb2.ExecuteSkillRequest(skill_id="noop", parameters=parameters)
        for _ in range(50):
            stub.ExecuteSkill(request)
        times = []
        for _ in range(calls):
            started_at = time.perf_counter()
            stub.ExecuteSkill(request)
            times.append(time.perf_counter() - started_at)
    return statistics.median(times) * 1e3


def tree_ms_per_task(address: str, tasks: int, repeats: int) -> float:
    solution = connect(address)
    skills, executive = solution.skills, solution.executive
    tree = BT.Sequence([skills.noop() for _ in range(tasks)])
    executive.run(tree)  # warm up
    times = []
    for _ in range(repeats):
        started_at = time.perf_counter()
        executive.run(tree)
        times.append(time.perf_counter() - started_at)
    return statistics.median(times) / tasks * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=5)
    results.add_argument(parser)
    args = parser.parse_args()
    with (
        started(skill_server_argv()) as skill_server,
        started(executive_argv(skill_server.address, extra=["--no-world"])) as executive,
    ):
        raw = raw_round_trip_ms(skill_server.address, args.tasks)
        per_task = tree_ms_per_task(executive.address, args.tasks, args.repeats)
        raw_after = raw_round_trip_ms(skill_server.address, args.tasks)
    baseline = statistics.median([raw, raw_after])
    print(
        f"raw unary ExecuteSkill(noop) round trip: {raw:.3f} ms before, {raw_after:.3f} ms "
        f"after (median of {args.tasks} each)"
    )
    print(
        f"Sequence of {args.tasks} Tasks via the executive: {per_task:.3f} ms per Task "
        f"(median of {args.repeats} runs)"
    )
    results.write(
        args,
        "task_overhead",
        {"raw_ms": baseline, "per_task_ms": per_task, "ratio": per_task / baseline},
    )
    print(f"bench task_overhead: ratio {per_task / baseline:.2f} (target {TARGET})")


if __name__ == "__main__":
    main()

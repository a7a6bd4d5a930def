"""A skill server's own overhead: raw ExecuteSkill(sleep 0.05) minus 50 ms, over a raw noop.

Starts a real skill server (examples/skills/basic.py) and calls it directly (unary gRPC,
one channel, no executive): the median round trip of `noop`, and of `sleep(0.05)`. What
the sleep call takes beyond its 50 ms is the server's cost of running a skill that
waits (its task, its timer, its context); divided by the bare noop round trip it is the
ratio (1.0: a waiting skill costs no more than an empty one).

    .venv/bin/python bench/skill_server.py [--calls 100]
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

from btexec.examples.v1 import basic_pb2
from btexec.v1 import skill_pb2, skill_pb2_grpc

from bench import results
from tests.support.processes import skill_server_argv, started

TARGET = 1.5
SLEEP = 0.05


def median_ms(stub: skill_pb2_grpc.SkillServiceStub, request: object, calls: int) -> float:
    for _ in range(min(calls, 20)):
        stub.ExecuteSkill(request)
    times = []
    for _ in range(calls):
        began = time.perf_counter()
        stub.ExecuteSkill(request)
        times.append(time.perf_counter() - began)
    return statistics.median(times) * 1e3


def request(skill_id: str, params: object) -> skill_pb2.ExecuteSkillRequest:
    packed = any_pb2.Any()
    packed.Pack(params)  # type: ignore[arg-type]
    return skill_pb2.ExecuteSkillRequest(skill_id=skill_id, parameters=packed)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=100)
    results.add_argument(parser)
    args = parser.parse_args()
    noop = request("noop", empty_pb2.Empty())
    sleep = request("sleep", basic_pb2.SleepParams(seconds=SLEEP))
    with started(skill_server_argv()) as server, grpc.insecure_channel(server.address) as channel:
        stub = skill_pb2_grpc.SkillServiceStub(channel)
        noops, sleeps = [], []
        for _ in range(3):  # interleaved, so the machine's noise hits both alike
            noops.append(median_ms(stub, noop, args.calls))
            sleeps.append(median_ms(stub, sleep, args.calls // 4 or 1))
    noop_ms, sleep_ms = statistics.median(noops), statistics.median(sleeps)
    overhead = sleep_ms - SLEEP * 1e3
    ratio = overhead / noop_ms
    print(f"raw noop round trip: {noop_ms:.3f} ms (median)")
    print(f"raw sleep({SLEEP:g}) round trip: {sleep_ms:.3f} ms: {overhead:.3f} ms beyond the sleep")
    results.write(args, "skill_server", {"noop_ms": noop_ms, "sleep_ms": sleep_ms, "ratio": ratio})
    print(f"bench skill_server: ratio {ratio:.2f} (target {TARGET})")


if __name__ == "__main__":
    main()

"""A skill server's own overhead: raw ExecuteSkill(sleep 0.05) minus 50 ms, over a raw noop.

Starts a real skill server (examples/skills/basic.py) and calls it directly (unary gRPC,
one channel, no executive): the median round trip of `noop`, and of `sleep(0.05)`. What
the sleep call takes beyond its 50 ms is the server's cost of running a skill that
waits (its task, its timer, its context); divided by the bare noop round trip it is the
ratio (1.0: a waiting skill costs no more than an empty one).

For scale it measures the same against a bare grpc.aio server in its own process (no SDK:
the handler awaits asyncio.sleep itself; `--serve-bare` is that server): what the bare one
takes beyond the sleep is gRPC's and the machine's (the wake-ups of the client's, the
server's loop and gRPC's poller threads after 50 ms idle), not the SDK's. Two figures
separate the two: a noop sent after the client has idled 50 ms (the same wake-ups, no
skill waiting), and each server's CPU per call (all its threads, from
/proc/<pid>/task/*/schedstat: what load on the machine does not inflate).

    .venv/bin/python bench/skill_server.py [--calls 100]
"""

from __future__ import annotations

import argparse
import asyncio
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


def median_ms(
    stub: skill_pb2_grpc.SkillServiceStub, request: object, calls: int, idle: float = 0.0
) -> float:
    """The median round trip; with `idle`, each call is sent after the client slept that
    long (its threads, and the server's, gone idle as during a sleeping skill)."""
    for _ in range(min(calls, 20)):
        stub.ExecuteSkill(request)
    times = []
    for _ in range(calls):
        if idle:
            time.sleep(idle)
        began = time.perf_counter()
        stub.ExecuteSkill(request)
        times.append(time.perf_counter() - began)
    return statistics.median(times) * 1e3


def cpu_ns(pid: int) -> int:
    """CPU time of every thread of a process, in ns (schedstat: finer than /proc/stat's
    10 ms ticks, which a few dozen calls would not even reach)."""
    total = 0
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            total += int((task / "schedstat").read_text().split()[0])
        except (FileNotFoundError, ProcessLookupError):  # a thread that has just ended
            continue
    return total


def cpu_us_per_call(
    pid: int, stub: skill_pb2_grpc.SkillServiceStub, request: object, calls: int
) -> float:
    began = cpu_ns(pid)
    for _ in range(calls):
        stub.ExecuteSkill(request)
    return (cpu_ns(pid) - began) / calls / 1e3


def request(skill_id: str, params: object) -> skill_pb2.ExecuteSkillRequest:
    packed = any_pb2.Any()
    packed.Pack(params)  # type: ignore[arg-type]
    return skill_pb2.ExecuteSkillRequest(skill_id=skill_id, parameters=packed)


class BareServicer(skill_pb2_grpc.SkillServiceServicer):
    """noop and sleep with nothing around them: the floor any skill server stands on."""

    async def ExecuteSkill(
        self, request: skill_pb2.ExecuteSkillRequest, context: object
    ) -> skill_pb2.ExecuteSkillResponse:
        if request.skill_id == "sleep":
            params = basic_pb2.SleepParams()
            request.parameters.Unpack(params)
            await asyncio.sleep(params.seconds)
        return skill_pb2.ExecuteSkillResponse()


async def serve_bare() -> None:
    server = grpc.aio.server()
    skill_pb2_grpc.add_SkillServiceServicer_to_server(BareServicer(), server)
    port = server.add_insecure_port("127.0.0.1:0")
    await server.start()
    print(f"bare grpc.aio server listening on 127.0.0.1:{port}", flush=True)
    await server.wait_for_termination()


def measure(argv: list[str], calls: int) -> dict[str, float]:
    """Median round trips in ms (noop, sleep, noop after idling) and the server's CPU per
    call in us (noop, sleep), interleaved so noise hits all alike; medians of 3 rounds."""
    noop = request("noop", empty_pb2.Empty())
    sleep = request("sleep", basic_pb2.SleepParams(seconds=SLEEP))
    rounds: dict[str, list[float]] = {}
    with started(argv) as server, grpc.insecure_channel(server.address) as channel:
        stub = skill_pb2_grpc.SkillServiceStub(channel)
        pid = server.process.pid
        few = calls // 4 or 1
        for _ in range(3):
            for name, figure in (
                ("noop_ms", median_ms(stub, noop, calls)),
                ("sleep_ms", median_ms(stub, sleep, few)),
                ("idle_noop_ms", median_ms(stub, noop, few, idle=SLEEP)),
                ("noop_cpu_us", cpu_us_per_call(pid, stub, noop, calls)),
                ("sleep_cpu_us", cpu_us_per_call(pid, stub, sleep, few)),
            ):
                rounds.setdefault(name, []).append(figure)
    return {name: statistics.median(values) for name, values in rounds.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=100)
    parser.add_argument("--serve-bare", action="store_true", help=argparse.SUPPRESS)
    results.add_argument(parser)
    args = parser.parse_args()
    if args.serve_bare:
        asyncio.run(serve_bare())
        return
    sdk = measure(skill_server_argv(), args.calls)
    bare = measure([sys.executable, __file__, "--serve-bare"], args.calls)
    overhead = sdk["sleep_ms"] - SLEEP * 1e3
    ratio = overhead / sdk["noop_ms"]
    bare_overhead = bare["sleep_ms"] - SLEEP * 1e3
    print(f"raw noop round trip: {sdk['noop_ms']:.3f} ms (median)")
    print(
        f"raw sleep({SLEEP:g}) round trip: {sdk['sleep_ms']:.3f} ms: "
        f"{overhead:.3f} ms beyond the sleep"
    )
    print(
        f"bare grpc.aio server (no SDK): noop {bare['noop_ms']:.3f} ms, sleep({SLEEP:g}) "
        f"{bare_overhead:.3f} ms beyond the sleep: ratio {bare_overhead / bare['noop_ms']:.2f}"
    )
    print(
        f"noop after the client idled {SLEEP:g} s (wake-ups, no skill waiting): "
        f"{sdk['idle_noop_ms']:.3f} ms (bare server {bare['idle_noop_ms']:.3f} ms)"
    )
    print(
        f"server CPU per call, all threads: noop {sdk['noop_cpu_us']:.0f} us, "
        f"sleep {sdk['sleep_cpu_us']:.0f} us (bare server {bare['noop_cpu_us']:.0f} us, "
        f"{bare['sleep_cpu_us']:.0f} us)"
    )
    figures = {"noop_ms": sdk["noop_ms"], "sleep_ms": sdk["sleep_ms"], "ratio": ratio}
    figures |= {"bare_noop_ms": bare["noop_ms"], "bare_sleep_ms": bare["sleep_ms"]}
    figures |= {name: value for name, value in sdk.items() if "idle" in name or "cpu" in name}
    figures |= {f"bare_{name}": v for name, v in bare.items() if "idle" in name or "cpu" in name}
    results.write(args, "skill_server", figures)
    print(f"bench skill_server: ratio {ratio:.2f} (target {TARGET})")


if __name__ == "__main__":
    main()

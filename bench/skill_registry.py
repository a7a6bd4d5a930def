"""Benchmark: the skill registry under hostile registrations and a skill server's death.

Starts a real executive and a real skill server (examples/skills/basic.py). It measures
(a) how long a legitimate RegisterSkillServer takes while 4 registrations to addresses that
accept connections but never answer ("black holes") are pending, and, when the registry
reports server health, (b) the time from killing the skill server (SIGKILL) until ListSkills
shows it UNAVAILABLE and (c) from restarting it on the same port until it is SERVING again.
Medians over rounds.

    .venv/bin/python bench/skill_registry.py [--rounds 5]
"""

from __future__ import annotations

import argparse
import socket
import statistics
import sys
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path

import grpc

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from btexec.v1 import skill_pb2, skill_pb2_grpc

from tests.support.processes import executive_argv, skill_server_argv, start_server, started

TARGET_SECONDS = 0.25  # a legitimate registration, with 4 black holes pending
BLACK_HOLES = 4


def black_holes(stack: ExitStack, count: int) -> list[str]:
    """Listening sockets nobody accepts on: connections complete, nothing ever answers."""
    addresses = []
    for _ in range(count):
        hole = stack.enter_context(socket.socket())
        hole.bind(("127.0.0.1", 0))
        hole.listen(64)
        addresses.append(f"127.0.0.1:{hole.getsockname()[1]}")
    return addresses


def registration_seconds(stub: skill_pb2_grpc.SkillRegistryStub, legit: str) -> float:
    with ExitStack() as stack:
        pending = [
            stub.RegisterSkillServer.future(
                skill_pb2.RegisterSkillServerRequest(address=address), timeout=60
            )
            for address in black_holes(stack, BLACK_HOLES)
        ]
        time.sleep(0.2)  # let the executive start dialing them (a bench, not a test)
        started_at = time.perf_counter()
        stub.RegisterSkillServer(skill_pb2.RegisterSkillServerRequest(address=legit), timeout=60)
        elapsed = time.perf_counter() - started_at
        still_pending = sum(not call.done() for call in pending)
        for call in pending:
            call.cancel()
    print(f"  legit registration {elapsed * 1e3:.1f} ms ({still_pending} black holes pending)")
    return elapsed


def until(condition: Callable[[], bool], within: float = 30.0) -> float:
    started_at = time.perf_counter()
    while not condition():
        if time.perf_counter() - started_at > within:
            raise RuntimeError(f"condition not reached within {within} s")
        time.sleep(0.002)
    return time.perf_counter() - started_at


def state_of(stub: skill_pb2_grpc.SkillRegistryStub, address: str) -> str:
    response = stub.ListSkills(skill_pb2.ListSkillsRequest(), timeout=10)
    for server in response.servers:
        if server.address == address:
            return skill_pb2.SkillServerState.Name(server.state).removeprefix("SKILL_SERVER_STATE_")
    return "missing"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    with (
        started(skill_server_argv()) as skill_server,
        started(executive_argv(extra=["--no-world"])) as executive,
        grpc.insecure_channel(executive.address) as channel,
    ):
        stub = skill_pb2_grpc.SkillRegistryStub(channel)
        print(f"registration with {BLACK_HOLES} black-hole registrations pending:")
        latencies = [registration_seconds(stub, skill_server.address) for _ in range(args.rounds)]
        downs, ups = [], []
        server = skill_server
        listed = stub.ListSkills(skill_pb2.ListSkillsRequest(), timeout=10)
        if getattr(listed, "servers", None):  # an executive that reports server health
            port, address = skill_server.port, skill_server.address
            for _ in range(args.rounds):
                server.process.kill()
                downs.append(until(lambda: state_of(stub, address) == "UNAVAILABLE"))
                server.process.wait(5)
                server = start_server([*skill_server_argv()[:-1], f"127.0.0.1:{port}"])
                ups.append(until(lambda: state_of(stub, address) == "SERVING"))
                print(
                    f"  kill -> UNAVAILABLE {downs[-1] * 1e3:.1f} ms,"
                    f" restart -> SERVING {ups[-1] * 1e3:.1f} ms"
                )
            server.stop()
    median = statistics.median(latencies)
    print(f"legit registration: median {median * 1e3:.1f} ms over {args.rounds} rounds")
    if downs:
        print(f"kill -> UNAVAILABLE: median {statistics.median(downs) * 1e3:.1f} ms")
        print(f"restart (ready line) -> SERVING: median {statistics.median(ups) * 1e3:.1f} ms")
    print(f"bench skill_registry: ratio {median / TARGET_SECONDS:.2f} (target 1.0)")


if __name__ == "__main__":
    main()

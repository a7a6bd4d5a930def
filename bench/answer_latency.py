"""What "committed before told" costs a client: the latency of each operation RPC.

Starts the example skill server and an executive on an SQLite file (or `--db :memory:`),
then runs one small operation at a time (a Task calling echo): CreateOperation,
StartOperation, WaitOperation, GetOperation. Every answer now waits for the commit of
what it reports (DESIGN §10); this prints the median and 90th percentile of each.

    .venv/bin/python bench/answer_latency.py [--runs 200] [--db memory|sqlite]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import grpc

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from btexec.v1 import executive_pb2_grpc

from tests.support.processes import BTEXEC, skill_server_argv, started

TARGET_MS = 20.0  # a whole create-start-wait of one Task, median


def tree() -> bt.BehaviorTree:
    call = bt.BehaviorCall(skill_id="echo")
    call.parameters.Pack(basic_pb2.EchoParams(text="x"))
    return bt.BehaviorTree(name="one", root=bt.Node(id=1, task=bt.TaskNode(call_behavior=call)))


def measure(address: str, runs: int) -> dict[str, list[float]]:
    times: dict[str, list[float]] = {"create": [], "start": [], "wait": [], "get": [], "all": []}
    with grpc.insecure_channel(address) as channel:
        ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
        request = ex.CreateOperationRequest(behavior_tree=tree())
        for index in range(runs + 10):  # the first 10 warm up
            began = time.perf_counter()
            name = ops.CreateOperation(request).name
            created = time.perf_counter()
            ops.StartOperation(ex.StartOperationRequest(name=name))
            started_at = time.perf_counter()
            wait = ex.WaitOperationRequest(name=name)
            wait.timeout.FromSeconds(10)
            ops.WaitOperation(wait)
            waited = time.perf_counter()
            ops.GetOperation(ex.GetOperationRequest(name=name))
            got = time.perf_counter()
            if index >= 10:
                for key, value in (
                    ("create", created - began),
                    ("start", started_at - created),
                    ("wait", waited - started_at),
                    ("get", got - waited),
                    ("all", waited - began),
                ):
                    times[key].append(value * 1000)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=200)
    parser.add_argument("--db", choices=["memory", "sqlite"], default="sqlite")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder, started(skill_server_argv()) as skills:
        db = ":memory:" if args.db == "memory" else str(Path(folder) / "record.db")
        argv = [BTEXEC, "serve", "--listen", "127.0.0.1:0", "--db", db, "--no-world"]
        with started([*argv, "--skill-server", skills.address]) as executive:
            times = measure(executive.address, args.runs)
    print(f"store: {args.db}; {args.runs} operations, one at a time (ms)")
    for key, values in times.items():
        p90 = statistics.quantiles(values, n=10)[-1]
        print(f"  {key:>6}: median {statistics.median(values):6.2f}   p90 {p90:6.2f}")
    median = statistics.median(times["all"])
    print(f"bench answer_latency: ratio {median / TARGET_MS:.2f} (target 1.0)")


if __name__ == "__main__":
    main()

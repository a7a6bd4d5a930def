"""How long Create, Start and Get of a large tree hold the executive's loop.

Starts a real skill server and executive (SQLite record in a temporary folder, --max-nodes
raised to the largest size measured) and, for each size, creates a tree (a Sequence of one
long sleep and noop Tasks, as bench/tree_memory.py), starts it, gets it (node states
rendered) and cancels it, reading the loop's hold (DiagnosticsService: the lag the
executive itself caused) after each call. Each call is measured REPEAT times; the median is
printed. The verdict's ratio is the worst median over 50 ms (DESIGN §10) up to the default
--max-nodes (bench default sizes: 100,000, 50,000, 25,000).

    .venv/bin/python bench/large_tree_calls.py [--sizes 100000,50000,25000]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import grpc

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from btexec.server.compiler import DEFAULT_MAX_NODES
from btexec.v1 import diagnostics_pb2, diagnostics_pb2_grpc, executive_pb2_grpc
from btexec.v1 import executive_pb2 as ex

from bench.tree_memory import MESSAGE_LIMIT, large_tree
from tests.support.processes import executive_argv, skill_server_argv, started

REPEAT = 3
LIMIT_MS = 50.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", default="100000,50000,25000")
    args = parser.parse_args()
    sizes = [int(size) for size in args.sizes.split(",")]
    options = [
        ("grpc.max_send_message_length", MESSAGE_LIMIT),
        ("grpc.max_receive_message_length", MESSAGE_LIMIT),
    ]
    extra = ["--no-world", "--max-nodes", str(max(sizes) + 1)]
    results: dict[int, dict[str, list[float]]] = {}
    with (
        tempfile.TemporaryDirectory() as folder,
        started(skill_server_argv()) as skills,
        started(
            executive_argv(skills.address, extra=[*extra, "--db", str(Path(folder) / "r.db")])
        ) as exe,
        grpc.insecure_channel(exe.address, options=options) as channel,
    ):
        ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
        diagnostics = diagnostics_pb2_grpc.DiagnosticsServiceStub(channel)

        def held(call: Callable[[], object]) -> tuple[float, object]:
            time.sleep(0.05)  # the probe ticks every 10 ms: let it see an idle loop first
            diagnostics.GetDiagnostics(
                diagnostics_pb2.GetDiagnosticsRequest(reset_loop_lag_max=True)
            )
            answer = call()
            time.sleep(0.05)  # and the tick after the call
            figures = diagnostics.GetDiagnostics(diagnostics_pb2.GetDiagnosticsRequest())
            return figures.loop_hold_max.ToNanoseconds() / 1e6, answer

        for size in sizes:
            tree = large_tree(size)
            timings = results.setdefault(size, {"create": [], "start": [], "get": []})
            for _ in range(REPEAT):
                ms, created = held(
                    partial(ops.CreateOperation, ex.CreateOperationRequest(behavior_tree=tree))
                )
                timings["create"].append(ms)
                name = created.name  # type: ignore[attr-defined]
                ms, _ = held(partial(ops.StartOperation, ex.StartOperationRequest(name=name)))
                timings["start"].append(ms)
                ms, _ = held(partial(ops.GetOperation, ex.GetOperationRequest(name=name)))
                timings["get"].append(ms)
                ops.CancelOperation(ex.CancelOperationRequest(name=name))
                ops.WaitOperation(ex.WaitOperationRequest(name=name))
                ops.DeleteOperation(ex.DeleteOperationRequest(name=name))
    print(f"loop hold per call (ms, median of {REPEAT}; SQLite record)")
    worst = 0.0
    for size, timings in results.items():
        medians = {call: statistics.median(values) for call, values in timings.items()}
        line = "  ".join(f"{call} {value:6.1f}" for call, value in medians.items())
        print(f"  {size:>7} nodes: {line}")
        if size <= DEFAULT_MAX_NODES:
            worst = max(worst, *medians.values())
    print(f"bench large_tree_calls: ratio {worst / LIMIT_MS:.2f} (target 1.0)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

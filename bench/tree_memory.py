"""What a large tree costs the executive: RSS per node, and what a refused tree leaves behind.

Starts a real skill server and a real executive (SQLite record in a temporary folder) and
reads the executive's RSS from /proc. It creates a tree of N nodes (a Sequence of one long
sleep and N-2 noop Tasks, the smallest realistic node), then starts it, and reports the RSS
growth per node for the accepted and the running operation. Then it sends a tree one node
over the executive's --max-nodes limit and reports the RSS the refusal left behind. It also
times ListOperations while the large operation runs (its answer renders every live tree).

    .venv/bin/python bench/tree_memory.py [--nodes 99999]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import grpc

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import diagnostics_pb2, diagnostics_pb2_grpc, executive_pb2_grpc
from btexec.v1 import executive_pb2 as ex

from tests.support.processes import executive_argv, skill_server_argv, started

MAX_NODES = 100_000
TARGET_BYTES_PER_NODE = 600.0
MESSAGE_LIMIT = 64 * 1024 * 1024


def rss_bytes(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def large_tree(nodes: int) -> bt.BehaviorTree:
    """One Sequence: a 60 s sleep first (the operation stays RUNNING), then noops."""
    sleep = bt.BehaviorCall(skill_id="sleep")
    sleep.parameters.Pack(basic_pb2.SleepParams(seconds=60.0))
    children = [bt.Node(id=2, task=bt.TaskNode(call_behavior=sleep))]
    noop = bt.TaskNode(call_behavior=bt.BehaviorCall(skill_id="noop"))
    children += [bt.Node(id=i, task=noop) for i in range(3, nodes + 1)]
    return bt.BehaviorTree(
        name="large", root=bt.Node(id=1, sequence=bt.SequenceNode(children=children))
    )


def settle(pid: int) -> int:
    """RSS once it stops moving (the executive may still be freeing a request)."""
    last = rss_bytes(pid)
    for _ in range(20):
        time.sleep(0.1)
        now = rss_bytes(pid)
        if abs(now - last) < 256 * 1024:
            return now
        last = now
    return last


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--nodes", type=int, default=MAX_NODES - 1)
    args = parser.parse_args()
    options = [
        ("grpc.max_send_message_length", MESSAGE_LIMIT),
        ("grpc.max_receive_message_length", MESSAGE_LIMIT),
    ]
    with (
        tempfile.TemporaryDirectory() as folder,
        started(skill_server_argv()) as skills,
        started(
            executive_argv(
                skills.address,
                extra=[
                    "--no-world",
                    "--db",
                    str(Path(folder) / "record.db"),
                    "--max-nodes",
                    str(MAX_NODES),  # above the served default: memory per node at this size
                ],
            )
        ) as executive,
        grpc.insecure_channel(executive.address, options=options) as channel,
    ):
        ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
        diagnostics = diagnostics_pb2_grpc.DiagnosticsServiceStub(channel)
        lags: dict[str, float] = {}

        def lag(phase: str) -> None:
            """The loop lag maximum since the last call, in ms (and a new window)."""
            answer = diagnostics.GetDiagnostics(
                diagnostics_pb2.GetDiagnosticsRequest(reset_loop_lag_max=True)
            )
            lags[phase] = answer.loop_lag_max.ToNanoseconds() / 1e6

        pid = executive.process.pid
        tree = large_tree(args.nodes)
        size = tree.ByteSize()
        # Warm up the code paths once with a small tree, so the figures are the tree's.
        warm = ops.CreateOperation(ex.CreateOperationRequest(behavior_tree=large_tree(100)))
        ops.DeleteOperation(ex.DeleteOperationRequest(name=warm.name))
        base = settle(pid)
        lag("warm-up")
        created = ops.CreateOperation(ex.CreateOperationRequest(behavior_tree=tree), timeout=120)
        lag("CreateOperation")
        accepted = settle(pid)
        ops.StartOperation(ex.StartOperationRequest(name=created.name), timeout=60)
        lag("StartOperation")
        running = settle(pid)
        lag("running")
        began = time.perf_counter()
        ops.ListOperations(ex.ListOperationsRequest(), timeout=60)
        listing = time.perf_counter() - began
        lag("ListOperations")
        ops.GetOperation(ex.GetOperationRequest(name=created.name), timeout=60)
        lag("GetOperation")
        before_refusal = settle(pid)
        refused = large_tree(MAX_NODES + 1)
        code = "OK"
        try:
            ops.CreateOperation(ex.CreateOperationRequest(behavior_tree=refused), timeout=120)
        except grpc.RpcError as error:
            code = error.code().name
        after_refusal = settle(pid)
        lag("refused CreateOperation")
        ops.CancelOperation(ex.CancelOperationRequest(name=created.name))
    per_node_accepted = (accepted - base) / args.nodes
    per_node_running = (running - base) / args.nodes
    print(f"tree: {args.nodes} nodes, {size / 1e6:.2f} MB on the wire")
    print(f"RSS base {base / 1e6:.1f} MB")
    print(f"accepted: +{(accepted - base) / 1e6:.1f} MB = {per_node_accepted:.0f} bytes/node")
    print(f"running:  +{(running - base) / 1e6:.1f} MB = {per_node_running:.0f} bytes/node")
    print(f"ListOperations with it running: {listing * 1e3:.0f} ms")
    print(
        f"refused {MAX_NODES + 1}-node tree ({code}): "
        f"RSS +{(after_refusal - before_refusal) / 1e6:.1f} MB left behind"
    )
    print("loop lag max: " + ", ".join(f"{phase} {ms:.0f} ms" for phase, ms in lags.items()))
    ratio = per_node_running / TARGET_BYTES_PER_NODE
    print(f"bench tree_memory: ratio {ratio:.2f} (target 1.0)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

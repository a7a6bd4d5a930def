"""Benchmark 2: control-flow overhead per node against py_trees.

A tree of N non-Task nodes (Sequence, Loop, Branch on a bare boolean key,
Data) runs in-process through the real OperationManager with every event
recorded (numbered, committed to the store, visible to watchers); µs per node
is compared with py_trees ticking a Sequence of N Success behaviours in the
same process. Also shows how the per-node time changes from 100 to 10,000.

Both sides are timed in process CPU time (time.process_time: every thread of this
process, so the SQLite store's writer thread counts too), not wall time: the machine is
shared, and wall time moved with whatever else ran (a run of 100 nodes takes ~1 ms).

    .venv/bin/python bench/control_flow.py [--repeats 7] [--store memory|sqlite]
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import py_trees
from btexec.server import collector
from btexec.server.cel_values import unpack_any
from btexec.server.operations import OperationManager
from btexec.server.store.base import Store
from btexec.server.store.memory import MemoryStore
from btexec.v1 import behavior_tree_pb2 as bt
from google.protobuf import any_pb2, wrappers_pb2

from bench import results

TARGET = 0.6  # issue 10: at 10,000 nodes, 0.6 of py_trees per node
TARGET_SMALL = 1.0  # at 100 nodes: the fixed per-operation cost dominates there


class NoSkills:
    def get(self, skill_id: str) -> None:
        return None

    async def call(self, *args: object) -> any_pb2.Any:
        raise AssertionError("no skills in this benchmark")


resolve = unpack_any  # the values here are well-known types, from the default pool


def build_tree(size: int) -> tuple[bt.BehaviorTree, int]:
    """A Sequence of groups [Branch(flag) -> Data, Loop(max 1) -> Data]; returns (tree, nodes)."""
    ids = iter(range(1, 10 * size + 10))
    flag = any_pb2.Any()
    flag.Pack(wrappers_pb2.BoolValue(value=True))
    number = any_pb2.Any()
    number.Pack(wrappers_pb2.Int64Value(value=7))

    def data(key: str, value: any_pb2.Any) -> bt.Node:
        write = bt.DataNode.CreateOrUpdate(blackboard_key=key, proto=value)
        return bt.Node(id=next(ids), data=bt.DataNode(create_or_update=write))

    children = [data("flag", flag)]
    count = 2  # root + first data
    while count + 4 <= size:
        branch = bt.BranchNode()
        getattr(branch, "if").blackboard.cel_expression = "flag"
        branch.then.CopyFrom(data("x", number))
        loop = bt.LoopNode(max_times=1)
        loop.do.CopyFrom(data("y", number))
        children.append(bt.Node(id=next(ids), branch=branch))
        children.append(bt.Node(id=next(ids), loop=loop))
        count += 4
    while count < size:
        children.append(data("z", number))
        count += 1
    root = bt.Node(id=next(ids), sequence=bt.SequenceNode(children=children))
    return bt.BehaviorTree(name=f"control-flow-{size}", root=root), count


async def btexec_run_seconds(manager: OperationManager, tree: bt.BehaviorTree) -> tuple[float, int]:
    """One run of a freshly created operation, until its last event is committed."""
    operation = manager.create(tree)
    await manager.writer.drain()
    gc.collect()
    started = time.process_time()
    manager.start(operation.id)
    await operation.done.wait()
    await operation.log.wait_committed(operation.log.last_sequence)
    elapsed = time.process_time() - started
    assert operation.failure is None, operation.failure
    events = operation.log.last_sequence  # the log keeps only its last events in memory
    manager.delete(operation.id)
    return elapsed, events


def py_trees_tree(size: int) -> tuple[py_trees.trees.BehaviourTree, py_trees.behaviour.Behaviour]:
    children = [py_trees.behaviours.Success(name=f"s{i}") for i in range(size - 1)]
    root = py_trees.composites.Sequence(name="root", memory=True, children=children)
    return py_trees.trees.BehaviourTree(root), root


def py_trees_run_seconds(
    tree: py_trees.trees.BehaviourTree, root: py_trees.behaviour.Behaviour
) -> float:
    gc.collect()
    started = time.process_time()
    tree.tick()
    elapsed = time.process_time() - started
    assert root.status == py_trees.common.Status.SUCCESS
    return elapsed


def repeats_for(size: int, repeats: int) -> int:
    """Runs per size: a 100-node run takes ~1 ms, and a median of 7 such short runs on a busy
    machine was mostly noise (4x apart between back-to-back runs), so small trees get
    proportionally more runs (70 at 100 nodes), large ones `repeats`."""
    return max(repeats, repeats * 1000 // size)


async def measure(size: int, repeats: int, store: Store) -> tuple[float, float, int, int]:
    """(btexec µs/node, py_trees µs/node, nodes, events per run), runs interleaved so that
    noise on the machine hits both alike."""
    manager = OperationManager(NoSkills(), resolve, store)  # type: ignore[arg-type]
    tree, nodes = build_tree(size)
    theirs_tree, theirs_root = py_trees_tree(nodes)
    ours, theirs = [], []
    events = 0
    for _ in range(3):  # warm up both
        await btexec_run_seconds(manager, tree)
        py_trees_run_seconds(theirs_tree, theirs_root)
    for _ in range(repeats_for(size, repeats)):
        elapsed, events = await btexec_run_seconds(manager, tree)
        ours.append(elapsed)
        theirs.append(py_trees_run_seconds(theirs_tree, theirs_root))
    await manager.close()
    per_node = 1e6 / nodes
    return statistics.median(ours) * per_node, statistics.median(theirs) * per_node, nodes, events


def make_store(kind: str, folder: Path) -> Store:
    if kind == "memory":
        return MemoryStore()
    from btexec.server.store.sqlite import SqliteStore

    return SqliteStore(str(folder / f"bench-{time.monotonic_ns()}.db"))


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--store", choices=["memory", "sqlite"], default="memory")
    parser.add_argument("--sizes", type=int, nargs="+", default=[100, 300, 1000, 3000, 10_000])
    results.add_argument(parser)
    args = parser.parse_args()
    # As the executive does once start-up has loaded everything (cli._settle, with the same
    # collector.settle): what is loaded (modules, descriptors, the CEL grammar) is frozen,
    # so each full collection does not walk it all again. Both sides run with it.
    collector.settle()
    with tempfile.TemporaryDirectory() as folder:
        print(
            f"store: {args.store}; process CPU time; median of {args.repeats} runs each "
            f"({repeats_for(args.sizes[0], args.repeats)} at {args.sizes[0]} nodes)"
        )
        print(
            f"{'nodes':>7} {'events':>7} {'btexec us/node':>15} {'py_trees us/node':>17} "
            f"{'ratio':>6}"
        )
        ratio = 0.0
        flat = []
        rows = []
        for size in args.sizes:
            store = make_store(args.store, Path(folder))
            ours, theirs, nodes, events = await measure(size, args.repeats, store)
            ratio = ours / theirs
            flat.append(ours)
            rows.append({"nodes": nodes, "events": events, "us_per_node": ours, "py_trees": theirs})
            print(f"{nodes:>7} {events:>7} {ours:>15.2f} {theirs:>17.2f} {ratio:>6.2f}")
        print(f"per-node time 100 -> 10,000 nodes: x{flat[-1] / flat[0]:.2f} (flat is 1.0)")
    results.write(args, "control_flow", {"store": args.store, "rows": rows})
    small = rows[0]["us_per_node"] / rows[0]["py_trees"]
    print(f"bench control_flow_small: ratio {small:.2f} (target {TARGET_SMALL})")
    print(f"bench control_flow: ratio {ratio:.2f} (target {TARGET})")


if __name__ == "__main__":
    asyncio.run(main())

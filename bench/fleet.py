"""Fleet bench (issue 15): many executives on one PostgreSQL record, and what the record costs.

1. The record's overhead: the control-flow bench's tree (bench/control_flow.py, --size
   nodes of Sequence, Branch, Loop and Data) runs in this process through the real
   OperationManager, every event committed before it counts as done, on the in-memory
   store and on the PostgreSQL record (a real server), runs interleaved; the median of
   each pair's ratio (PostgreSQL run / the in-memory run before it) is
   `bench fleet_pg_overhead: ratio X (target 1.5)`.
2. Scale: for M = 1, 2, 4, 8, M real executives (`btexec serve --db postgresql://… --cell
   cell-i`, one skill server for all) on one PostgreSQL server, each driven by its own
   client thread for --seconds: the control-flow tree (--cell-size nodes) and the load
   tree (bench/load.py's: --tasks `noop` Tasks), one after the other, each created, started
   and waited for. Events committed per second is the growth of the record's event count
   (sum of event_batches.count) over the window, divided by it; also operations per second,
   commits (batch rows) per second, bytes of record and of WAL per event, and the
   PostgreSQL server's own CPU (share of one core, and microseconds per event): docs/scale.md
   sizes a factory from these.
3. Small commits: 1 and 8 cells, each its own thread and store, committing --commits batches
   of --per-commit events straight through PostgresStore.append_events (a real cell's skills
   return one by one, so its commits are small): commits per second, and the server's CPU
   and WAL per commit.

The server is a throwaway cluster made by initdb in a temporary folder
(tests/support/postgres.py), with PostgreSQL's defaults (fsync and synchronous commit on).
Without PostgreSQL's binaries the bench says how to install them and exits 0.

    .venv/bin/python bench/fleet.py [--seconds 8] [--executives 1 2 4 8] [--repeats 7]
"""

from __future__ import annotations

import argparse
import asyncio
import concurrent.futures
import gc
import os
import statistics
import sys
import threading
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import grpc
import psycopg
from btexec.server.operations import OperationManager
from btexec.server.store.base import Store
from btexec.server.store.memory import MemoryStore
from btexec.server.store.postgres import PostgresStore
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from btexec.v1 import executive_pb2_grpc

from bench import results
from bench.control_flow import NoSkills, btexec_run_seconds, build_tree, resolve
from bench.load import small_tree
from tests.support.postgres import INSTALL_HINT, PostgresServer, binaries
from tests.support.processes import (
    BTEXEC,
    ServerProcess,
    skill_server_argv,
    start_server,
    started,
)

TARGET = 1.5


async def overhead(url: str, size: int, repeats: int) -> dict[str, float]:
    """Median seconds per run on each store, runs interleaved."""
    tree, nodes = build_tree(size)
    stores: dict[str, Store] = {
        "memory": MemoryStore(),
        "postgres": PostgresStore(url, "overhead"),
    }
    managers = {
        kind: OperationManager(NoSkills(), resolve, store) for kind, store in stores.items()
    }
    times: dict[str, list[float]] = {kind: [] for kind in managers}
    events = 0
    for manager in managers.values():
        await btexec_run_seconds(manager, tree)  # warm up
    for _ in range(repeats):
        for kind, manager in managers.items():
            elapsed, events = await btexec_run_seconds(manager, tree)
            times[kind].append(elapsed)
    for manager in managers.values():
        await manager.close()
    figures = {kind: statistics.median(values) for kind, values in times.items()}
    # Each PostgreSQL run against the in-memory run right before it: the machine's load
    # changes from second to second (other work on two shared cores), alike for a pair.
    figures["ratio"] = statistics.median(
        pg / memory for pg, memory in zip(times["postgres"], times["memory"], strict=True)
    )
    figures["nodes"] = nodes
    figures["events"] = events
    return figures


def small_commits(
    server: PostgresServer, writers: int, commits: int, per_commit: int
) -> dict[str, float]:
    """`writers` cells (one thread and store each) committing `commits` batches of
    `per_commit` events each, as a cell whose skills return one by one does: commits per
    second in all, and the server's CPU and WAL per commit."""
    from tests.store.conftest import events, record

    url = server.create_database()
    stores = [PostgresStore(url, f"small-{i}") for i in range(writers)]
    for i, store in enumerate(stores):
        store.save_operation(record(f"small-{i}"))

    def write(index: int) -> None:
        store = stores[index]
        for n in range(commits):
            store.append_events(events(f"small-{index}", n * per_commit + 1, per_commit))

    _, _, _, wal0 = record_totals(url)
    cpu0 = server_cpu_seconds(server)
    began = time.monotonic()
    threads = [threading.Thread(target=write, args=(i,)) for i in range(writers)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    elapsed = time.monotonic() - began
    cpu = server_cpu_seconds(server) - cpu0
    _, _, size, wal1 = record_totals(url)
    for store in stores:
        store.close()
    total = writers * commits
    return {
        "writers": writers,
        "per_commit": per_commit,
        "commits_per_s": total / elapsed,
        "server_us_per_commit": cpu * 1e6 / total,
        "wal_bytes_per_commit": (wal1 - wal0) / total,
        "record_bytes_per_commit": size / total,
    }


class Driver(threading.Thread):
    """One executive's client: control-flow and load trees, one after the other."""

    def __init__(self, address: str, trees: list[bt.BehaviorTree], until: float) -> None:
        super().__init__(daemon=True)
        self.channel = grpc.insecure_channel(address)
        self.stub = executive_pb2_grpc.ExecutiveServiceStub(self.channel)
        self.trees = trees
        self.until = until
        self.done = 0
        self.failed: list[str] = []

    def run_one(self, tree: bt.BehaviorTree) -> None:
        created = self.stub.CreateOperation(ex.CreateOperationRequest(behavior_tree=tree))
        self.stub.StartOperation(ex.StartOperationRequest(name=created.name))
        request = ex.WaitOperationRequest(name=created.name)
        request.timeout.FromSeconds(120)
        ended = self.stub.WaitOperation(request, timeout=130)
        meta = ex.RunMetadata()
        ended.metadata.Unpack(meta)
        if meta.state != ex.OPERATION_STATE_SUCCEEDED:
            self.failed.append(f"{created.name}: {ex.OperationState.Name(meta.state)}")

    def run(self) -> None:
        turn = 0
        try:
            while time.monotonic() < self.until:
                self.run_one(self.trees[turn % len(self.trees)])
                turn += 1
                self.done += 1
        except grpc.RpcError as error:
            self.failed.append(f"{error.code()}: {error.details()}")
        finally:
            self.channel.close()


def record_totals(url: str) -> tuple[int, int, int, int]:
    """(events, batch rows, bytes of the events table with its indexes, WAL position in
    bytes) of the record."""
    with psycopg.connect(url, autocommit=True) as conn:
        row = conn.execute(
            "SELECT coalesce(sum(count), 0), count(*), "
            "pg_total_relation_size('btexec.event_batches'), "
            "pg_wal_lsn_diff(pg_current_wal_lsn(), '0/0') FROM btexec.event_batches"
        ).fetchone()
    assert row is not None
    return int(row[0]), int(row[1]), int(row[2]), int(row[3])


def server_cpu_seconds(server: PostgresServer) -> float:
    """User + system CPU of the postmaster and all its processes (Linux /proc)."""
    postmaster = int((server.data / "postmaster.pid").read_text().split()[0])
    tick = os.sysconf("SC_CLK_TCK")
    total = 0.0
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        pid, ppid = int(entry.name), int(fields[1])
        if pid == postmaster or ppid == postmaster:
            total += (int(fields[11]) + int(fields[12])) / tick
    return total


def fleet_round(
    server: PostgresServer, skills: str, count: int, args: argparse.Namespace
) -> dict[str, Any]:
    url = server.create_database()
    argv = [BTEXEC, "serve", "--listen", "127.0.0.1:0", "--no-world", "--db", url]
    with concurrent.futures.ThreadPoolExecutor(count) as pool:
        starting = [
            pool.submit(
                start_server, [*argv, "--cell", f"cell-{i}", "--skill-server", skills], 60.0
            )
            for i in range(count)
        ]
        executives: list[ServerProcess] = [f.result() for f in starting]
    try:
        control, _ = build_tree(args.cell_size)
        trees = [control, small_tree(args.tasks)]
        for executive in executives:  # warm up: each tree once on each
            warm = Driver(executive.address, trees, 0.0)
            for tree in trees:
                warm.run_one(tree)
            warm.channel.close()
        events0, rows0, _, wal0 = record_totals(url)
        cpu0 = server_cpu_seconds(server)
        began = time.monotonic()
        drivers = [Driver(e.address, trees, began + args.seconds) for e in executives]
        for driver in drivers:
            driver.start()
        for driver in drivers:
            driver.join()
        elapsed = time.monotonic() - began
        cpu = server_cpu_seconds(server) - cpu0
        events1, rows1, size, wal1 = record_totals(url)
    finally:
        for executive in executives:
            executive.stop()
    failed = [f for d in drivers for f in d.failed]
    return {
        "executives": count,
        "seconds": elapsed,
        "events_per_s": (events1 - events0) / elapsed,
        "commits_per_s": (rows1 - rows0) / elapsed,
        "operations_per_s": sum(d.done for d in drivers) / elapsed,
        "bytes_per_event": size / max(events1, 1),
        "events_per_commit": (events1 - events0) / max(rows1 - rows0, 1),
        "wal_bytes_per_event": (wal1 - wal0) / max(events1 - events0, 1),
        "server_cpu_share": cpu / elapsed,  # of one core
        "server_us_per_event": cpu * 1e6 / max(events1 - events0, 1),
        "failed": failed,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--executives", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--repeats", type=int, default=11)
    parser.add_argument("--size", type=int, default=10_000, help="overhead tree's nodes")
    parser.add_argument("--cell-size", type=int, default=1000, help="each cell's control tree")
    parser.add_argument("--tasks", type=int, default=20, help="the load tree's noop Tasks")
    parser.add_argument("--commits", type=int, default=2000, help="small commits per writer")
    parser.add_argument("--per-commit", type=int, default=3, help="events per small commit")
    parser.add_argument("--no-fleet", action="store_true", help="skip the M-executive rounds")
    results.add_argument(parser)
    args = parser.parse_args()
    folder = binaries()
    if folder is None:
        print(f"bench fleet: skipped, no PostgreSQL server binaries; {INSTALL_HINT}")
        return 0
    server = PostgresServer(folder)
    try:
        server.start()
        figures = asyncio.run(overhead(server.create_database(), args.size, args.repeats))
        gc.collect()
        ratio = figures["ratio"]
        print(
            f"control-flow tree, {figures['nodes']:.0f} nodes, {figures['events']:.0f} events, "
            f"median of {args.repeats}: memory {figures['memory'] * 1e3:.1f} ms, "
            f"PostgreSQL {figures['postgres'] * 1e3:.1f} ms"
        )
        rounds = []
        with started(skill_server_argv()) as skill_process:
            skills = skill_process.address
            print(
                f"{'cells':>5} {'events/s':>9} {'per cell':>9} {'commits/s':>9} "
                f"{'events/commit':>13} {'ops/s':>7} {'B/event':>8} {'WAL B/ev':>8} "
                f"{'server CPU':>10} {'us/ev':>6}"
            )
            for count in [] if args.no_fleet else args.executives:
                row = fleet_round(server, skills, count, args)
                rounds.append(row)
                print(
                    f"{count:>5} {row['events_per_s']:>9.0f} "
                    f"{row['events_per_s'] / count:>9.0f} {row['commits_per_s']:>9.0f} "
                    f"{row['events_per_commit']:>13.1f} {row['operations_per_s']:>7.1f} "
                    f"{row['bytes_per_event']:>8.1f} {row['wal_bytes_per_event']:>8.1f} "
                    f"{row['server_cpu_share']:>9.0%} {row['server_us_per_event']:>6.1f}",
                    flush=True,
                )
                for failure in row["failed"][:3]:
                    print(f"      failed: {failure}")
        print(f"small commits ({args.per_commit} events each), one thread and cell per writer:")
        print(
            f"{'writers':>7} {'commits/s':>9} {'server us/commit':>16} {'WAL B/commit':>12} "
            f"{'record B/commit':>15}"
        )
        small = []
        for writers in (1, 8):
            row = small_commits(server, writers, args.commits, args.per_commit)
            small.append(row)
            print(
                f"{writers:>7} {row['commits_per_s']:>9.0f} {row['server_us_per_commit']:>16.0f} "
                f"{row['wal_bytes_per_commit']:>12.0f} {row['record_bytes_per_commit']:>15.0f}",
                flush=True,
            )
    finally:
        server.remove()
    results.write(args, "fleet", {"overhead": figures, "rounds": rounds, "small_commits": small})
    print(f"bench fleet_pg_overhead: ratio {ratio:.2f} (target {TARGET})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Event fan-out under load: 30 operations at once, each watched by 10 (then 1) streams.

Starts a real skill server (examples/skills/basic.py) and a real executive with the SQLite
record in a temporary folder. Client processes (--processes, asyncio + grpc.aio each) keep
--slots operations running for --seconds: each slot creates a Sequence of --tasks `noop`
Tasks, opens --watchers WatchOperation streams on it, waits until each is in place (its
initial metadata, which the executive sends once the stream is subscribed), starts it and
waits until every stream has seen its end, then the next. Each live event's latency is the
receipt time minus the event's own `time` (one machine, one clock); events created before
the stream was in place (CreateOperation's, sent as history) are checked but not timed.
Once the executive has stopped, every operation's events are read back from the record
(SqliteStore) and each stream is checked against them: lost (in the record, never
received), duplicated, out of order.

Printed per load: operations/s, events delivered/s (all streams together), latency
p50/p90/p99, lost/duplicated/out-of-order, the executive's CPU (% of one core, user+system
over the run) and its record writer process's, the executive's RSS (end and peak), the skill
server's CPU, the load average. The 30 x 1
load prints `bench fanout_single: ratio X (target 1.0)` (X = p99 / 50 ms); last comes
`bench fanout: ratio X (target 1.0)` for 30 x 10 (X = p99 / 100 ms), issue 10's targets.

The client uses WatchOperationBatches (one message per committed batch) when the executive
offers it, else WatchOperation; --per-event forces WatchOperation (what an older client
sees).

    .venv/bin/python bench/load.py [--seconds 30] [--watchers 10 1] [--per-event]
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing
import os
import resource
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import grpc

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from btexec.v1 import executive_pb2_grpc

from bench import results
from tests.support.processes import executive_argv, skill_server_argv, started

TERMINAL = {
    ex.OPERATION_STATE_SUCCEEDED,
    ex.OPERATION_STATE_FAILED,
    ex.OPERATION_STATE_CANCELED,
}
TARGET_MS = {10: 100.0, 1: 50.0}  # p99 targets of issue 10, by watchers per operation


def small_tree(tasks: int) -> bt.BehaviorTree:
    children = [
        bt.Node(
            id=i + 2, name=f"t{i}", task=bt.TaskNode(call_behavior=bt.BehaviorCall(skill_id="noop"))
        )
        for i in range(tasks)
    ]
    root = bt.Node(id=1, name="load", sequence=bt.SequenceNode(children=children))
    return bt.BehaviorTree(name="fanout", root=root)


@dataclass
class SlotResult:
    """What one client process saw: per operation, each stream's sequences in order."""

    streams: dict[str, list[list[int]]] = field(default_factory=dict)
    latencies_ms: list[float] = field(default_factory=list)
    failed: int = 0
    errors: list[str] = field(default_factory=list)
    cpu_seconds: float = 0.0  # this client process's, user + system


async def _watch(
    stub: Any, name: str, batched: bool, latencies: list[float], ready: asyncio.Event
) -> list[int]:
    """One stream until the operation's terminal event: the sequences received, in order."""
    sequences: list[int] = []
    request = ex.WatchOperationRequest(name=name)
    call = (stub.WatchOperationBatches if batched else stub.WatchOperation)(request)
    await call.initial_metadata()  # the executive sends it once the stream is in place
    opened = time.time_ns()
    ready.set()
    async for message in call:
        now = time.time_ns()
        for event in message.events if batched else (message,):
            sequences.append(event.sequence)
            created = event.time.ToNanoseconds()
            if created >= opened:  # live; older ones (CreateOperation's) are history
                latencies.append((now - created) / 1e6)
            if event.operation_state in TERMINAL:
                return sequences
    return sequences


async def _slot(
    stub: Any, deadline: float, watchers: int, tree: bt.BehaviorTree, batched: bool, out: SlotResult
) -> None:
    while time.monotonic() < deadline:
        try:
            name = (await stub.CreateOperation(ex.CreateOperationRequest(behavior_tree=tree))).name
            readies = [asyncio.Event() for _ in range(watchers)]
            streams = [
                asyncio.create_task(_watch(stub, name, batched, out.latencies_ms, ready))
                for ready in readies
            ]
            for ready in readies:
                await ready.wait()
            await stub.StartOperation(ex.StartOperationRequest(name=name))
            out.streams[name.rsplit("/", 1)[-1]] = list(await asyncio.gather(*streams))
        except grpc.aio.AioRpcError as error:
            out.failed += 1
            out.errors.append(f"{error.code().name}: {error.details()}")


async def _client(
    address: str, slots: int, seconds: float, watchers: int, tasks: int, per_event: bool
) -> SlotResult:
    out = SlotResult()
    tree = small_tree(tasks)
    async with grpc.aio.insecure_channel(address) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        batched = not per_event and hasattr(stub, "WatchOperationBatches")
        deadline = time.monotonic() + seconds
        await asyncio.gather(
            *(_slot(stub, deadline, watchers, tree, batched, out) for _ in range(slots))
        )
    return out


def client_process(args: tuple[str, int, float, int, int, bool]) -> SlotResult:
    out = asyncio.run(_client(*args))
    usage = resource.getrusage(resource.RUSAGE_SELF)
    out.cpu_seconds = usage.ru_utime + usage.ru_stime
    return out


def cpu_seconds(pid: int) -> float:
    """User + system CPU of a process (all its threads), from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def children(pid: int) -> list[int]:
    """The processes `pid` started (the executive's record writer, writer_process.py)."""
    found: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(child) for child in (task / "children").read_text().split()]
    return found


def status_kb(pid: int, key: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1])
    raise RuntimeError(f"no {key} for pid {pid}")


def percentile(values: list[float], fraction: float) -> float:
    if not values:
        return float("nan")
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(fraction * len(ordered)))]


def check(streams: dict[str, list[list[int]]], db: Path) -> tuple[int, int, int, int]:
    """(lost, duplicated, out of order, events in the record) over every stream."""
    from btexec.server.store.sqlite import SqliteStore

    store = SqliteStore(str(db))
    lost = duplicated = disordered = recorded = 0
    try:
        for ident, received in streams.items():
            events = store.events(ident, 0)
            last_execution = max((e.execution for e in events), default=0)
            expected = {e.sequence for e in events if e.execution == last_execution}
            known = {e.sequence for e in events}
            recorded += len(events)
            for sequences in received:
                seen: set[int] = set()
                previous = 0
                for sequence in sequences:
                    if sequence in seen:
                        duplicated += 1
                    elif sequence < previous:
                        disordered += 1
                    if sequence not in known:
                        lost += 1  # shown but not in the record: as bad as a lost one
                    seen.add(sequence)
                    previous = max(previous, sequence)
                lost += len(expected - seen)
    finally:
        close = getattr(store, "close", None)
        if close is not None:
            close()
    return lost, duplicated, disordered, recorded


def profiler(args: argparse.Namespace, pid: int, watchers: int) -> subprocess.Popen[bytes] | None:
    """py-spy recording the executive for the load's length (--py-spy), if asked."""
    if not args.py_spy:
        return None
    out = f"{args.py_spy}.{watchers}w.txt"
    print(f"  py-spy: collapsed stacks of the executive in {out}")
    return subprocess.Popen(
        [
            str(Path(sys.executable).parent / "py-spy"),
            "record",
            "--pid",
            str(pid),
            "--rate",
            "200",
            "--duration",
            str(int(args.seconds)),
            "--format",
            "raw",
            "--gil",
            *(["--native"] if args.native else []),
            "--output",
            out,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )


def run_load(args: argparse.Namespace, watchers: int) -> dict[str, Any]:
    load_average = os.getloadavg()
    with tempfile.TemporaryDirectory() as folder:
        db = Path(folder) / "record.db"
        with started(skill_server_argv()) as skills:
            argv = executive_argv(skills.address, extra=["--no-world"])
            argv[argv.index(":memory:")] = str(db)
            with started(argv) as exe:
                pid = exe.process.pid
                spy = profiler(args, pid, watchers)
                writers = children(pid)
                cpu0, skill_cpu0 = cpu_seconds(pid), cpu_seconds(skills.process.pid)
                writer_cpu0 = sum(cpu_seconds(child) for child in writers)
                began = time.monotonic()
                shares = [args.slots // args.processes] * args.processes
                for i in range(args.slots % args.processes):
                    shares[i] += 1
                jobs = [
                    (exe.address, share, args.seconds, watchers, args.tasks, args.per_event)
                    for share in shares
                ]
                with multiprocessing.get_context("spawn").Pool(args.processes) as pool:
                    parts = pool.map(client_process, jobs)
                elapsed = time.monotonic() - began
                cpu = (cpu_seconds(pid) - cpu0) / elapsed
                writer_cpu = (sum(cpu_seconds(child) for child in writers) - writer_cpu0) / elapsed
                skill_cpu = (cpu_seconds(skills.process.pid) - skill_cpu0) / elapsed
                rss_mb, peak_mb = status_kb(pid, "VmRSS") / 1e3, status_kb(pid, "VmHWM") / 1e3
                if spy is not None:
                    spy.wait(60)
        streams: dict[str, list[list[int]]] = {}
        latencies: list[float] = []
        failed = 0
        errors: list[str] = []
        for part in parts:
            streams.update(part.streams)
            latencies += part.latencies_ms
            failed += part.failed
            errors += part.errors
        client_cpu = sum(part.cpu_seconds for part in parts) / elapsed
        lost, duplicated, disordered, recorded = check(streams, db)
    figures = {
        "watchers": watchers,
        "slots": args.slots,
        "seconds": elapsed,
        "operations": len(streams),
        "operations_per_s": len(streams) / elapsed,
        "events_delivered_per_s": len(latencies) / elapsed,
        "events_recorded": recorded,
        "p50_ms": percentile(latencies, 0.50),
        "p90_ms": percentile(latencies, 0.90),
        "p99_ms": percentile(latencies, 0.99),
        "lost": lost,
        "duplicated": duplicated,
        "out_of_order": disordered,
        "failed": failed,
        "executive_cpu": cpu,
        "record_writer_cpu": writer_cpu,
        "skill_server_cpu": skill_cpu,
        "client_cpu": client_cpu,
        "rss_mb": rss_mb,
        "peak_rss_mb": peak_mb,
        "load_average": load_average,
        "latency_percentiles_ms": [percentile(latencies, q / 1000) for q in range(0, 1000, 5)],
    }
    print(
        f"{args.slots} operations x {watchers} watchers, {args.tasks} noop Tasks each, "
        f"{elapsed:.1f} s, SQLite record, {args.processes} client processes"
        f"{' (WatchOperation per event)' if args.per_event else ''}"
    )
    print("  load average before: " + " ".join(f"{v:.2f}" for v in load_average))
    print(
        f"  operations: {len(streams)} ({figures['operations_per_s']:.1f}/s), {failed} failed; "
        f"events delivered: {len(latencies)} ({figures['events_delivered_per_s']:.0f}/s)"
    )
    for error in sorted(set(errors))[:5]:
        print(f"  error: {error}")
    print(
        f"  latency event time -> receipt: p50 {figures['p50_ms']:.1f} ms, "
        f"p90 {figures['p90_ms']:.1f} ms, p99 {figures['p99_ms']:.1f} ms"
    )
    print(
        f"  checked against the record ({recorded} events): lost {lost}, "
        f"duplicated {duplicated}, out of order {disordered}"
    )
    print(
        f"  executive CPU {cpu * 100:.0f}% of a core and its record writer process "
        f"{writer_cpu * 100:.0f}%, RSS {rss_mb:.0f} MB (peak {peak_mb:.0f}); "
        f"skill server CPU {skill_cpu * 100:.0f}%; clients {client_cpu * 100:.0f}%"
    )
    return figures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--slots", type=int, default=30, help="operations at once")
    parser.add_argument("--tasks", type=int, default=20, help="noop Tasks per operation")
    parser.add_argument("--watchers", type=int, nargs="+", default=[10, 1])
    parser.add_argument("--processes", type=int, default=2, help="client processes")
    parser.add_argument("--per-event", action="store_true", help="use WatchOperation")
    parser.add_argument("--py-spy", default="", help="profile the executive: PREFIX of files")
    parser.add_argument("--native", action="store_true", help="py-spy: C frames too")
    results.add_argument(parser)
    args = parser.parse_args()
    loads = [run_load(args, watchers) for watchers in args.watchers]
    results.write(args, "fanout", {"loads": loads})
    verdicts = []
    for figures in loads:
        target = TARGET_MS.get(figures["watchers"], 100.0)
        name = "fanout" if figures["watchers"] == 10 else f"fanout_{figures['watchers']}_watcher"
        broken = figures["lost"] + figures["duplicated"] + figures["out_of_order"]
        ratio = figures["p99_ms"] / target if not broken else float("inf")
        verdicts.append((name == "fanout", f"bench {name}: ratio {ratio:.2f} (target 1.0)"))
    for _, line in sorted(verdicts):  # bench fanout last
        print(line)
    return 0 if all(f["operations"] for f in loads) else 1


if __name__ == "__main__":
    sys.exit(main())

"""Sustained load under the default limits: does the executive's memory stay bounded?

Starts a real skill server (examples/skills/basic.py) and a real executive with the SQLite
record in a temporary folder and every limit at its default. Client threads then create,
start and wait for small operations (a Sequence of an echo Task writing a value and a
noop) without pause for --seconds, while the executive's RSS (/proc) and the operations
finished so far are sampled every half second.

Printed: operations per second; RSS growth per 1,000 operations (the slope of RSS against
operations in the second half, once the in-memory retention and the caches are full, so
warm-up is not counted); the record's growth per 1,000 operations (the database file and
its write-ahead log apart); the largest event-loop lag and hold (DiagnosticsService: the hold
is the part the executive itself caused, not the machine's other load); the executive's
garbage collections (bench/gc_timing.py wraps it); the load average. The verdict's
ratio is the RSS growth per 1,000 operations over TARGET_MB_PER_1000: memory is bounded
when finished operations are not kept.

    .venv/bin/python bench/memory_load.py [--seconds 30] [--clients 4]
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import grpc

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from btexec.examples.v1 import basic_pb2
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import diagnostics_pb2, diagnostics_pb2_grpc, executive_pb2_grpc
from btexec.v1 import executive_pb2 as ex

from bench import gc_timing
from tests.support.processes import PYTHON, executive_argv, skill_server_argv, started

TARGET_MB_PER_1000 = 2.0
SAMPLE_SECONDS = 0.5


def small_tree(client: int) -> bt.BehaviorTree:
    echo = bt.BehaviorCall(skill_id="echo", return_value_name="said")
    echo.parameters.Pack(basic_pb2.EchoParams(text=f"client {client}", number=1.0))
    noop = bt.BehaviorCall(skill_id="noop")
    children = [
        bt.Node(id=2, name="say", task=bt.TaskNode(call_behavior=echo)),
        bt.Node(id=3, name="rest", task=bt.TaskNode(call_behavior=noop)),
    ]
    root = bt.Node(id=1, name="load", sequence=bt.SequenceNode(children=children))
    return bt.BehaviorTree(name="load", root=root)


def rss_bytes(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def record_bytes(db: Path) -> tuple[int, int]:
    """(the database file, its write-ahead log) in bytes."""
    wal = db.with_name(db.name + "-wal")
    return db.stat().st_size, wal.stat().st_size if wal.exists() else 0


class Load:
    """Client threads running operations until told to stop; counts what finished."""

    def __init__(self, address: str, clients: int) -> None:
        self.address = address
        self.done = 0
        self.failed = 0
        self.errors: list[str] = []
        self.stop = threading.Event()
        self._lock = threading.Lock()
        self.threads = [
            threading.Thread(target=self._client, args=(i,), daemon=True) for i in range(clients)
        ]

    def _client(self, index: int) -> None:
        tree = small_tree(index)
        with grpc.insecure_channel(self.address) as channel:
            ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
            while not self.stop.is_set():
                try:
                    name = ops.CreateOperation(
                        ex.CreateOperationRequest(behavior_tree=tree), timeout=30
                    ).name
                    ops.StartOperation(ex.StartOperationRequest(name=name), timeout=30)
                    answer = ops.WaitOperation(ex.WaitOperationRequest(name=name), timeout=30)
                except grpc.RpcError as error:
                    with self._lock:
                        self.failed += 1
                        self.errors.append(f"{error.code().name}: {error.details()}")
                    continue
                with self._lock:
                    if answer.done and not answer.HasField("error"):
                        self.done += 1
                    else:
                        self.failed += 1

    def __enter__(self) -> Load:
        for thread in self.threads:
            thread.start()
        return self

    def __exit__(self, *_: object) -> None:
        self.stop.set()
        for thread in self.threads:
            thread.join(60)


def slope(xs: list[float], ys: list[float]) -> float:
    """Least-squares slope of ys against xs."""
    mean_x, mean_y = statistics.fmean(xs), statistics.fmean(ys)
    var = sum((x - mean_x) ** 2 for x in xs)
    return sum((x - mean_x) * (y - mean_y) for x, y in zip(xs, ys, strict=True)) / var


def timed(argv: list[str]) -> list[str]:
    """The executive's argv run through bench/gc_timing.py (its collections timed)."""
    return [PYTHON, str(Path(gc_timing.__file__)), *argv[1:]]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--clients", type=int, default=4)
    args = parser.parse_args()
    load_average = os.getloadavg()
    with tempfile.TemporaryDirectory() as folder:
        db = Path(folder) / "record.db"
        with (
            started(skill_server_argv()) as skills,
            started(
                timed(executive_argv(skills.address, extra=["--no-world", "--db", str(db)]))
            ) as exe,
            grpc.insecure_channel(exe.address) as channel,
        ):
            diagnostics = diagnostics_pb2_grpc.DiagnosticsServiceStub(channel)
            reset = diagnostics_pb2.GetDiagnosticsRequest(reset_loop_lag_max=True)
            diagnostics.GetDiagnostics(reset)
            pid = exe.process.pid
            start_rss, start_record = rss_bytes(pid), record_bytes(db)
            samples: list[tuple[float, int, int]] = []
            wal_max = 0
            began = time.monotonic()
            os.kill(pid, signal.SIGUSR2)  # gc_timing: a new window
            with Load(exe.address, args.clients) as load:
                while (elapsed := time.monotonic() - began) < args.seconds:
                    time.sleep(SAMPLE_SECONDS)
                    samples.append((elapsed, load.done, rss_bytes(pid)))
                    wal_max = max(wal_max, record_bytes(db)[1])
            elapsed = time.monotonic() - began
            final = diagnostics.GetDiagnostics(diagnostics_pb2.GetDiagnosticsRequest())
            end_rss, end_record = rss_bytes(pid), record_bytes(db)
            os.kill(pid, signal.SIGUSR1)  # gc_timing: the window's figures
            deadline = time.monotonic() + 10
            while not (report := gc_timing.first_report(exe.output)):
                if time.monotonic() > deadline:
                    break
                time.sleep(0.05)
            census = next((line.strip() for line in exe.output if "gc census" in line), "")
        collections = gc_timing.parse(report)
    steady = [s for s in samples if s[0] >= args.seconds / 2]
    ops_axis = [s[1] / 1000 for s in steady]
    rss_per_1000 = slope(ops_axis, [s[2] / 1e6 for s in steady])
    thousands = max(load.done / 1000, 1e-9)
    db_per_1000 = (end_record[0] - start_record[0]) / 1e3 / thousands
    wal_per_1000 = (end_record[1] - start_record[1]) / 1e3 / thousands
    lag = final.loop_lag_max.ToNanoseconds() / 1e6
    hold = final.loop_hold_max.ToNanoseconds() / 1e6
    print(f"load: {args.clients} clients, {elapsed:.1f} s, SQLite record, default limits")
    print("load average before: " + " ".join(f"{value:.2f}" for value in load_average))
    print(f"operations: {load.done} succeeded ({load.done / elapsed:.0f}/s), {load.failed} failed")
    for error in sorted(set(load.errors))[:5]:
        print(f"  error: {error}")
    print(
        f"RSS: {start_rss / 1e6:.1f} -> {end_rss / 1e6:.1f} MB; growth in the second half: "
        f"{rss_per_1000:.2f} MB per 1,000 operations"
    )
    print(
        f"record: database {end_record[0] / 1e6:.2f} MB ({db_per_1000:.0f} KB per 1,000 "
        f"operations), WAL {end_record[1] / 1e6:.2f} MB ({wal_per_1000:.0f} KB per 1,000; "
        f"at most {wal_max / 1e6:.2f} MB seen)"
    )
    print(
        f"executive holds {final.operations_in_memory} operations in memory; "
        f"loop lag max {lag:.1f} ms, held by the executive {hold:.1f} ms"
    )
    for generation, (count, maximum, median) in sorted(collections.items()):
        print(f"gc gen{generation}: {count} collections, max {maximum:.2f} ms, median {median:.2f}")
    print(report.split(" (full:")[-1].removesuffix(")").join(["full collections: ", ""]))
    print(census)
    ratio = max(rss_per_1000, 0.0) / TARGET_MB_PER_1000
    print(f"bench memory_load: ratio {ratio:.2f} (target 1.0)")
    return 0 if load.done else 1


if __name__ == "__main__":
    sys.exit(main())

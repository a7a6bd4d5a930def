"""The record's cost: the control-flow tree with the SQLite store against the in-memory store.

Both stores run the same 10,000-node tree (bench/control_flow.py) in one process, runs
interleaved (memory, sqlite, memory, ...) so that noise on the machine hits both alike;
each run lasts until its last event is committed. Prints µs per node for each store, the
ratio of the medians, and events committed per second with SQLite.

    .venv/bin/python bench/store_overhead.py [--repeats 11] [--nodes 10000]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import tempfile
from pathlib import Path

from btexec.server.operations import OperationManager
from btexec.server.store.memory import MemoryStore
from btexec.server.store.sqlite import SqliteStore
from control_flow import NoSkills, btexec_run_seconds, build_tree, resolve

TARGET = 1.3


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=11)
    parser.add_argument("--nodes", type=int, default=10_000)
    args = parser.parse_args()
    tree, nodes = build_tree(args.nodes)
    with tempfile.TemporaryDirectory() as folder:
        memory = OperationManager(NoSkills(), resolve, MemoryStore())  # type: ignore[arg-type]
        sqlite = OperationManager(
            NoSkills(),
            resolve,  # type: ignore[arg-type]
            SqliteStore(str(Path(folder) / "bench.db")),
        )
        times: dict[str, list[float]] = {"memory": [], "sqlite": []}
        events = 0
        for manager in (memory, sqlite):  # warm up both
            await btexec_run_seconds(manager, tree)
        for _ in range(args.repeats):
            for name, manager in (("memory", memory), ("sqlite", sqlite)):
                elapsed, events = await btexec_run_seconds(manager, tree)
                times[name].append(elapsed)
        await memory.close()
        await sqlite.close()
    medians = {name: statistics.median(values) for name, values in times.items()}
    for name, median in medians.items():
        print(
            f"{name:>7}: {median / nodes * 1e6:6.2f} us/node  ({events} events per run, "
            f"median of {args.repeats})"
        )
    print(f"sqlite: {events / medians['sqlite']:,.0f} events recorded per second (whole run)")
    ratio = medians["sqlite"] / medians["memory"]
    print(f"bench store_overhead: ratio {ratio:.2f} (target {TARGET})")


if __name__ == "__main__":
    asyncio.run(main())

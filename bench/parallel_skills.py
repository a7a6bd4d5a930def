"""100 `sleep(0.1)` Tasks in one Parallel: are skill calls truly concurrent?

Starts a real skill server (examples/skills/basic.py) and a real executive (SQLite
record), then runs, through the client, a Parallel of --tasks Tasks each calling
sleep(--sleep). Wall time per run (client side: create and start, wait) over the sleep
is the ratio: 1.0 would be every call overlapping perfectly at no cost. It also prints the
CPU time per run of the client, the executive and the skill server (all their threads):
on a shared, loaded machine the wall time is noise, the CPU time much less so.

    .venv/bin/python bench/parallel_skills.py [--tasks 100] [--sleep 0.1] [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from btexec.client import BT, connect

from bench import results
from bench.load import cpu_seconds
from tests.support.processes import executive_argv, skill_server_argv, started

TARGET = 1.2


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", type=int, default=100)
    parser.add_argument("--sleep", type=float, default=0.1)
    parser.add_argument("--repeats", type=int, default=7)
    results.add_argument(parser)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder, started(skill_server_argv()) as skill_server:
        argv = executive_argv(skill_server.address, extra=["--no-world"])
        argv[argv.index(":memory:")] = str(Path(folder) / "record.db")
        with started(argv) as executive:
            solution = connect(executive.address)
            skills = solution.skills
            tree = BT.Parallel([skills.sleep(seconds=args.sleep) for _ in range(args.tasks)])
            solution.executive.run(tree)  # warm up
            pids = (executive.process.pid, skill_server.process.pid)
            cpu_before = [time.process_time(), *(cpu_seconds(pid) for pid in pids)]
            times = []
            for _ in range(args.repeats):
                began = time.perf_counter()
                solution.executive.run(tree)
                times.append(time.perf_counter() - began)
            cpu_after = [time.process_time(), *(cpu_seconds(pid) for pid in pids)]
    wall = statistics.median(times)
    ratio = wall / args.sleep
    spent = zip(cpu_before, cpu_after, strict=True)
    client, executive_cpu, skill_cpu = (
        (after - before) / args.repeats * 1e3 for before, after in spent
    )
    print(
        f"Parallel of {args.tasks} sleep({args.sleep:g}) Tasks: {wall * 1e3:.1f} ms wall "
        f"(median of {args.repeats}; min {min(times) * 1e3:.1f}, max {max(times) * 1e3:.1f})"
    )
    print(
        f"CPU per run: client {client:.1f} ms, executive {executive_cpu:.1f} ms, "
        f"skill server {skill_cpu:.1f} ms"
    )
    results.write(
        args,
        "parallel_skills",
        {
            "wall_ms": wall * 1e3,
            "ratio": ratio,
            "cpu_ms": {"client": client, "executive": executive_cpu, "skill_server": skill_cpu},
        },
    )
    print(f"bench parallel_skills: ratio {ratio:.2f} (target {TARGET})")


if __name__ == "__main__":
    main()

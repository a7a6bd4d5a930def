"""`make bench`: run every benchmark, each in its own process, and collect the verdicts."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHES = [
    "task_overhead.py",
    "control_flow.py",
    "cel_condition.py",
    "store_overhead.py",
    "tree_memory.py",
    "load.py",
    "floods.py",
    "skill_registry.py",
    "tls_overhead.py",
    "audit_overhead.py",
    "large_tree_calls.py",
    "answer_latency.py",
]


def main() -> int:
    verdicts = []
    for name in BENCHES:
        print(f"== {name}", flush=True)
        result = subprocess.run(
            [sys.executable, str(HERE / name)], text=True, stdout=subprocess.PIPE, check=False
        )
        print(result.stdout, end="", flush=True)
        lines = [line for line in result.stdout.splitlines() if line.startswith("bench ")]
        verdicts.append(lines[-1] if lines else f"bench {name}: FAILED (exit {result.returncode})")
    print("== summary")
    for verdict in verdicts:
        print(verdict)
    return 0


if __name__ == "__main__":
    sys.exit(main())

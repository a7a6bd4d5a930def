"""`make bench`: run every benchmark, each in its own process, and collect the verdicts.

Every `bench NAME: ratio X (target Y)` line a bench prints is a verdict (a bench may print
several); the summary lists them all. Benches that take `--json` (bench/results.py) hand
over their figures too: they are gathered into bench/results.json (not committed) and drawn
as docs/performance.svg (bench/plot.py).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results.json"
BENCHES = [
    "task_overhead.py",
    "control_flow.py",
    "cel_condition.py",
    "store_overhead.py",
    "tree_memory.py",
    "memory_load.py",
    "load.py",
    "parallel_skills.py",
    "skill_server.py",
    "floods.py",
    "skill_registry.py",
    "tls_overhead.py",
    "audit_overhead.py",
    "large_tree_calls.py",
    "answer_latency.py",
    "fleet.py",  # M executives on one PostgreSQL record (skips without PostgreSQL)
]
WITH_JSON = {
    "task_overhead.py",
    "control_flow.py",
    "load.py",
    "parallel_skills.py",
    "skill_server.py",
}


def main() -> int:
    verdicts: list[str] = []
    figures: dict[str, object] = {}
    with tempfile.TemporaryDirectory() as folder:
        for name in BENCHES:
            print(f"== {name}", flush=True)
            argv = [sys.executable, str(HERE / name)]
            out = Path(folder) / (name + ".json")
            if name in WITH_JSON:
                argv += ["--json", str(out)]
            result = subprocess.run(argv, text=True, stdout=subprocess.PIPE, check=False)
            print(result.stdout, end="", flush=True)
            lines = [line for line in result.stdout.splitlines() if line.startswith("bench ")]
            if result.returncode and not lines:
                lines = [f"bench {name}: FAILED (exit {result.returncode})"]
            verdicts += lines
            if out.exists():
                data = json.loads(out.read_text())
                figures[data.pop("name")] = data
    figures["verdicts"] = verdicts
    RESULTS.write_text(json.dumps(figures, indent=1))
    print(f"figures: {RESULTS}")
    plotted = subprocess.run([sys.executable, str(HERE / "plot.py"), str(RESULTS)], check=False)
    if plotted.returncode:
        print(f"plot: FAILED (exit {plotted.returncode})")
    print("== summary")
    for verdict in verdicts:
        print(verdict)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Draws docs/performance.svg from bench/results.json (`make bench` writes both).

Three panels: the latency distribution under load (bench/load.py, one curve per load), the
control-flow cost per node from 100 to 10,000 nodes next to py_trees (bench/control_flow.py),
and the per-Task overhead next to the raw round trip it is measured against
(bench/task_overhead.py, bench/skill_server.py, bench/parallel_skills.py), all in ms.

    .venv/bin/python bench/plot.py [bench/results.json] [--out docs/performance.svg]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt

REPO = Path(__file__).resolve().parents[1]


def latency_panel(axis: Any, fanout: dict[str, Any] | None) -> None:
    axis.set_title("event latency under load (bench/load.py)")
    if not fanout:
        axis.text(0.5, 0.5, "not measured", ha="center", transform=axis.transAxes)
        return
    for load in fanout["loads"]:
        values = load["latency_percentiles_ms"]
        fractions = [i / len(values) * 100 for i in range(len(values))]
        label = f"{load['slots']} ops x {load['watchers']} watchers: p99 {load['p99_ms']:.0f} ms"
        axis.plot(values, fractions, label=label)
    axis.axvline(100, color="grey", linestyle="--", linewidth=0.8)
    axis.text(100, 2, " 100 ms: the 30 x 10 target", fontsize=7, color="grey")
    axis.set_xscale("log")
    axis.set_xlabel("event time to receipt (ms, log)")
    axis.set_ylabel("events received within (%)")
    axis.legend(fontsize=7)


def control_flow_panel(axis: Any, control: dict[str, Any] | None) -> None:
    axis.set_title("control flow per node (bench/control_flow.py)")
    if not control:
        axis.text(0.5, 0.5, "not measured", ha="center", transform=axis.transAxes)
        return
    rows = control["rows"]
    nodes = [row["nodes"] for row in rows]
    axis.plot(nodes, [row["us_per_node"] for row in rows], marker="o", label="btexec")
    axis.plot(nodes, [row["py_trees"] for row in rows], marker="s", label="py_trees")
    axis.set_xscale("log")
    axis.set_xlabel("nodes in the tree (log)")
    axis.set_ylabel("µs per node")
    axis.set_ylim(bottom=0)
    axis.legend(fontsize=7)


def task_panel(axis: Any, figures: dict[str, Any]) -> None:
    axis.set_title("per-Task and skill-server overhead")
    bars: list[tuple[str, float]] = []
    task = figures.get("task_overhead")
    if task:
        bars += [
            ("raw noop\nround trip", task["raw_ms"]),
            ("per Task\n(500 in a Sequence)", task["per_task_ms"]),
        ]
    server = figures.get("skill_server")
    if server:
        bars.append(("sleep(0.05)\nbeyond 50 ms", server["sleep_ms"] - 50.0))
    parallel = figures.get("parallel_skills")
    if parallel:
        per_task = (parallel["wall_ms"] - 100.0) / 100
        bars.append(("Parallel of 100 sleep(0.1):\nbeyond 100 ms, per Task", per_task))
    if not bars:
        axis.text(0.5, 0.5, "not measured", ha="center", transform=axis.transAxes)
        return
    labels, values = zip(*bars, strict=True)
    axis.bar(labels, values, color=["#888", "#37a", "#a73", "#3a7"][: len(values)])
    for i, value in enumerate(values):
        axis.text(i, value, f"{value:.2f}", ha="center", va="bottom", fontsize=7)
    axis.set_ylabel("ms")
    axis.tick_params(axis="x", labelsize=6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results", nargs="?", default=str(REPO / "bench" / "results.json"))
    parser.add_argument("--out", default=str(REPO / "docs" / "performance.svg"))
    args = parser.parse_args()
    figures = json.loads(Path(args.results).read_text())
    figure, axes = plt.subplots(1, 3, figsize=(15, 4.5))
    latency_panel(axes[0], figures.get("fanout"))
    control_flow_panel(axes[1], figures.get("control_flow"))
    task_panel(axes[2], figures)
    figure.tight_layout()
    figure.savefig(args.out, metadata={"Date": None})  # no timestamp: a rerun diffs cleanly
    print(f"drew {args.out}")


if __name__ == "__main__":
    main()

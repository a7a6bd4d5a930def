"""Run `btexec` with its garbage collections timed, for benches (never in production).

A full (generation 2) collection scans every tracked object the process holds, on whichever
thread triggers it: on the executive's loop thread it holds the loop for its whole length.
This wrapper times each collection through `gc.callbacks`. SIGUSR2 starts a new window;
SIGUSR1 prints the window's figures and a census of the tracked objects (and so does the exit):

    gc timing: gen0 N max X ms, gen1 ..., gen2 N max X ms median Y ms total Z ms

    .venv/bin/python bench/gc_timing.py serve --listen 127.0.0.1:0 ...

`parse` reads that line back from a server's output (bench/memory_load.py uses it).
"""

from __future__ import annotations

import atexit
import gc
import re
import signal
import statistics
import sys
import time
from collections import Counter
from collections.abc import Iterable
from typing import Any

PREFIX = "gc timing: "


class _Timer:
    def __init__(self) -> None:
        self.durations: dict[int, list[float]] = {0: [], 1: [], 2: []}
        self.full: list[tuple[float, float, int]] = []  # (since start s, ms, objects freed)
        self._began = 0.0
        self._origin = time.perf_counter()

    def __call__(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._began = time.perf_counter()
        else:
            took = time.perf_counter() - self._began
            self.durations[int(info["generation"])].append(took)
            if info["generation"] == 2:
                self.full.append((self._began - self._origin, took * 1e3, int(info["collected"])))

    def summary(self) -> str:
        parts = []
        for generation, durations in self.durations.items():
            if not durations:
                parts.append(f"gen{generation} 0")
                continue
            parts.append(
                f"gen{generation} {len(durations)} max {max(durations) * 1e3:.2f} ms "
                f"median {statistics.median(durations) * 1e3:.2f} ms "
                f"total {sum(durations) * 1e3:.1f} ms"
            )
        full = "; ".join(f"at {at:.1f} s {ms:.1f} ms freed {freed}" for at, ms, freed in self.full)
        return PREFIX + ", ".join(parts) + f" (full: {full})"


def first_report(output: Iterable[str]) -> str:
    """The first "gc timing:" line of a wrapped server's output ("" if none yet)."""
    return next((line.strip() for line in output if line.startswith(PREFIX)), "")


def parse(line: str) -> dict[int, tuple[int, float, float]]:
    """generation -> (collections, max ms, median ms) from a "gc timing:" line."""
    found: dict[int, tuple[int, float, float]] = {}
    pattern = r"gen(\d) (\d+)((?: max [\d.]+ ms median [\d.]+ ms)?)"
    for generation, count, rest in re.findall(pattern, line.split(" (full:")[0]):
        numbers = re.findall(r"[\d.]+", rest)
        maximum, median = (float(numbers[0]), float(numbers[1])) if numbers else (0.0, 0.0)
        found[int(generation)] = (int(count), maximum, median)
    return found


def _census() -> str:
    """The tracked objects by type (the most numerous): what a full collection scans."""
    counts = Counter(type(thing).__qualname__ for thing in gc.get_objects())
    top = ", ".join(f"{name} {count}" for name, count in counts.most_common(12))
    return f"gc census: {sum(counts.values())} tracked: {top}"


def main() -> int:
    timer = _Timer()

    def report(*_: object) -> None:
        print(timer.summary(), flush=True)
        print(_census(), flush=True)

    def reset(*_: object) -> None:
        timer.__init__()  # type: ignore[misc]

    signal.signal(signal.SIGUSR1, report)
    signal.signal(signal.SIGUSR2, reset)
    gc.callbacks.append(timer)
    atexit.register(lambda: print(timer.summary(), flush=True))
    from btexec.server.cli import main as btexec_main

    return btexec_main(sys.argv[1:])


if __name__ == "__main__":
    sys.exit(main())

"""Run `btexec` with its garbage collections timed, for benches (never in production).

A full (generation 2) collection scans every tracked object the process holds, on whichever
thread triggers it: on the executive's loop thread it holds the loop for its whole length.
This wrapper times each collection through `gc.callbacks` and prints one line at exit:

    gc timing: gen0 N max X ms, gen1 ..., gen2 N max X ms median Y ms total Z ms

    .venv/bin/python bench/gc_timing.py serve --listen 127.0.0.1:0 ...

`parse` reads that line back from a server's output (bench/load.py uses it).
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
        self._began = 0.0

    def __call__(self, phase: str, info: dict[str, Any]) -> None:
        if phase == "start":
            self._began = time.perf_counter()
        else:
            self.durations[int(info["generation"])].append(time.perf_counter() - self._began)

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
        return PREFIX + ", ".join(parts)


def parse(output: Iterable[str]) -> dict[int, tuple[int, float, float]]:
    """generation -> (collections, max ms, median ms) from a wrapped server's output."""
    found: dict[int, tuple[int, float, float]] = {}
    for line in output:
        if not line.startswith(PREFIX):
            continue
        for generation, count, rest in re.findall(
            r"gen(\d) (\d+)((?: max [\d.]+ ms median [\d.]+ ms)?)", line
        ):
            numbers = re.findall(r"[\d.]+", rest)
            maximum, median = (float(numbers[0]), float(numbers[1])) if numbers else (0.0, 0.0)
            found[int(generation)] = (int(count), maximum, median)
    return found


def _census(*_: object) -> None:
    """SIGUSR1: the tracked objects by type (the most numerous), to see what a collection scans."""
    counts = Counter(type(thing).__qualname__ for thing in gc.get_objects())
    top = ", ".join(f"{name} {count}" for name, count in counts.most_common(15))
    print(f"gc census: {sum(counts.values())} tracked: {top}", flush=True)


def main() -> int:
    signal.signal(signal.SIGUSR1, _census)
    timer = _Timer()
    gc.callbacks.append(timer)
    atexit.register(lambda: print(timer.summary(), flush=True))
    from btexec.server.cli import main as btexec_main

    return btexec_main(sys.argv[1:])


if __name__ == "__main__":
    sys.exit(main())

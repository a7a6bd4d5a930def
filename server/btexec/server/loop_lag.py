"""How late the event loop runs what is due: the measure behind "the loop is never held".

Everything an operation does runs on the executive's one event loop (docs/architecture.md),
so a request, tree or expression that computes for a long time delays every other operation,
watcher and health check. The probe is a task that asks to wake every `interval` seconds and
records how late it actually woke; a loop held for 200 ms shows a lag of about 200 ms. It costs
one wake-up per interval (about 10 us of loop time at the default of 10 ms).

Wall-clock lag also counts time the operating system gave to other processes: on a loaded
machine an idle executive shows lags of 100 ms and more that no request caused. So each tick
also reads the process's CPU time: the *hold* of a tick is its lag, but at most the CPU time
the executive itself used meanwhile (all its threads: a thread holding the GIL holds the loop
too). A loop held by computation shows hold = lag; an executive waiting for a core shows
hold near 0. The hold is what DESIGN's "the loop is never held for more than 50 ms" bounds;
both are reported. Its blind spot: a loop blocked in synchronous I/O uses no CPU, so it would
show as lag only; nothing on the loop does such I/O (store reads run in threads).
"""

from __future__ import annotations

import asyncio
import contextlib
import time

PROBE_INTERVAL = 0.010
"""Seconds between probe ticks: short enough to see any hold worth reporting (the promise is
50 ms), long enough to cost nothing measurable."""


class LoopLagMonitor:
    """Measures the running loop's lag; `max` (wall clock) and `hold_max` (the part the
    process itself used the CPU for) are the largest seen since start or `reset()`."""

    def __init__(self, interval: float = PROBE_INTERVAL) -> None:
        self.interval = interval
        self.max = 0.0
        self.last = 0.0
        self.hold_max = 0.0
        self.since = time.time()
        self._task: asyncio.Task[None] | None = None

    def start(self) -> None:
        self._task = asyncio.create_task(self._probe(), name="loop-lag probe")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    def reset(self) -> None:
        """A new window: the next `max` covers only what happens from now on."""
        self.max = 0.0
        self.hold_max = 0.0
        self.since = time.time()

    async def _probe(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            due = loop.time() + self.interval
            cpu = time.process_time()
            await asyncio.sleep(self.interval)
            self.record(loop.time() - due, time.process_time() - cpu)

    def record(self, lag: float, cpu: float) -> None:
        """One tick: `lag` seconds late, while the process used `cpu` seconds of CPU."""
        self.last = max(lag, 0.0)
        if self.last > self.max:
            self.max = self.last
        hold = min(self.last, max(cpu, 0.0))
        if hold > self.hold_max:
            self.hold_max = hold

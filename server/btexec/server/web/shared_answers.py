"""An answer made at most once per `every` seconds per key, however many ask for it.

The fleet page shares two such answers between every page that watches it: one snapshot of
the record per state/cell filter (fleet.py), one health check per cell's executive
(fleet_health.py). What the record or the executives bear then grows with the filters and
the cells, not with the people watching. Callers that ask while the answer is being made
wait for that one (shielded: one caller leaving does not cancel it for the others); a fresh
answer is served as it is until `every` seconds after it was made. A make that raises is not
kept: every waiting caller gets the error, and the next one asks again.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable, Hashable
from typing import Generic, TypeVar

K = TypeVar("K", bound=Hashable)
V = TypeVar("V")


class SharedAnswers(Generic[K, V]):
    def __init__(self, make: Callable[[K], Awaitable[V]], every: float) -> None:
        self._make = make
        self._every = every
        self._made: dict[K, tuple[float, V]] = {}  # key -> (when made, monotonic; answer)
        self._pending: dict[K, asyncio.Task[V]] = {}

    async def get(self, key: K) -> V:
        made = self._made.get(key)
        if made is not None and time.monotonic() - made[0] < self._every:
            return made[1]
        task = self._pending.get(key)
        if task is None:
            task = self._pending[key] = asyncio.create_task(self._run(key))
            task.add_done_callback(lambda _: self._pending.pop(key, None))
        return await asyncio.shield(task)

    async def _run(self, key: K) -> V:
        answer = await self._make(key)
        self._made[key] = (time.monotonic(), answer)
        return answer

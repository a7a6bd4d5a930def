"""A Retry's waits between tries (RetryNode.backoff, semantics in behavior_tree.proto).

Without a wait, a Retry whose child always fails (a Fail, a skill server that is down)
runs as fast as the interpreter can: hundreds of thousands of events a second. So an
unlimited Retry without a backoff gets DEFAULT_UNLIMITED; a limited one keeps running its
tries back to back unless it asks for waits.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

from btexec.v1 import behavior_tree_pb2 as bt
from google.protobuf import duration_pb2

if TYPE_CHECKING:
    from btexec.server.context import ExecutionContext

MAX_DURATION_SECONDS = 315_576_000_000
"""The largest google.protobuf.Duration (10,000 years)."""

SUSPEND_CHECK_SECONDS = 0.05
"""How often a wait looks for a suspension request: SuspendOperation takes effect within this."""


class BackoffError(ValueError):
    """A backoff field that cannot be used; `field` is its name inside the Backoff."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


@dataclass(frozen=True, slots=True)
class Backoff:
    """Wait n (n = 0, 1, ...) is initial * multiplier**n seconds, capped at maximum."""

    initial: float
    multiplier: float = 1.0
    maximum: float = math.inf

    def delays(self) -> Iterator[float]:
        delay = min(self.initial, self.maximum)
        while True:
            yield delay
            delay = min(delay * self.multiplier, self.maximum, MAX_DURATION_SECONDS)


DEFAULT_UNLIMITED = Backoff(initial=0.1, multiplier=2.0, maximum=10.0)
"""The waits of a Retry with max_tries 0 and no backoff: 0.1, 0.2, 0.4 ... 10, 10 ... s."""


def _seconds(duration: duration_pb2.Duration, field: str) -> float:
    seconds, nanos = duration.seconds, duration.nanos
    if seconds < 0 or nanos < 0:
        raise BackoffError(field, f"must not be negative, got {seconds} s {nanos} ns")
    if seconds > MAX_DURATION_SECONDS or nanos > 999_999_999:
        raise BackoffError(
            field,
            f"out of the Duration range (seconds at most {MAX_DURATION_SECONDS}, "
            f"nanos at most 999999999), got {seconds} s {nanos} ns",
        )
    return seconds + nanos / 1e9


def backoff_of(retry: bt.RetryNode) -> Backoff | None:
    """The waits a Retry makes (None: no waits), checked; raises BackoffError."""
    if not retry.HasField("backoff"):
        return DEFAULT_UNLIMITED if retry.max_tries == 0 else None
    given = retry.backoff
    initial = _seconds(given.initial_delay, "initial_delay")
    multiplier = given.multiplier or 1.0
    if not math.isfinite(multiplier) or multiplier < 1.0:
        raise BackoffError(
            "multiplier", f"must be a finite number of at least 1 (0: unset), got {multiplier}"
        )
    maximum = math.inf
    if given.HasField("max_delay"):
        maximum = _seconds(given.max_delay, "max_delay")
        if maximum < initial:
            raise BackoffError(
                "max_delay", f"{maximum} s is shorter than initial_delay ({initial} s)"
            )
    if initial == 0.0:
        return None  # every wait is 0 s: the explicit way to retry back to back
    return Backoff(initial, multiplier, maximum)


async def wait(ctx: ExecutionContext, seconds: float) -> None:
    """Sleep between tries; a cancel ends it at once (asyncio cancellation), a suspension
    request holds it (the operation is SUSPENDED) and the rest of the wait follows resume."""
    loop = asyncio.get_running_loop()
    remaining = seconds
    while remaining > 0:
        if ctx.suspend_requested:
            await ctx.hold()
        started = loop.time()
        await asyncio.sleep(min(remaining, SUSPEND_CHECK_SECONDS))
        remaining -= loop.time() - started

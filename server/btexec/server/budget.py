"""What one execution of an operation may cost the executive before it is stopped.

A tree can be a flood without any bad input: a Retry with an empty backoff over a Fail, a
Loop without an end over a Data node. Each emits events as fast as the interpreter runs
(100,000s a second), and every event goes to memory and to the record. So each execution
has a budget; past it the operation FAILS with FAILURE_REASON_RESOURCE_EXHAUSTED (status
RESOURCE_EXHAUSTED) and a message naming the limit and its `btexec serve` flag, and the
executive and the other operations go on untouched.

- events: at most `max_events` per execution, and at most `max_events_per_second` on
  average over RATE_WINDOW_SECONDS (a flood is stopped within a fraction of a second; a
  burst of up to 2 s worth is fine). One window also always allows one whole pass over the
  tree (EVENTS_PER_NODE events per node): a large tree of instant nodes emits that many at
  once, legitimately (bench control_flow's 10,000 nodes: ~30,000 events in ~0.1 s), and only
  a repetition (a Loop or Retry going round without end) is a flood;
- record bytes: the events' estimated size in the record (EVENT_RECORD_BYTES each plus
  their failure message, or a blackboard write's key and value) at most
  `max_record_bytes` per execution;
- blackboard bytes: the keys and serialized values an operation's blackboard holds at
  most `max_blackboard_bytes` (a tree's write past it fails the operation; a client's
  UpdateValue past it is refused with RESOURCE_EXHAUSTED, the operation untouched).

A budget runs out inside the run (an event, a write): the run is cancelled and stops at
its next await, at most one interpreter slice (~5 ms, context.PACE_SECONDS) later, so
what it holds is bounded by the limit plus that slice's work.

The defaults, measured: a Loop over the fastest skill there is (echo over local gRPC,
~1 ms a call) emits ~3,000 events/s, four such Loops in a Parallel ~3,600/s; a Loop of real
motions (0.1 s or more) ~30/s. So the rate (10,000/s) leaves such Loops a 3x margin and
stops an instant-node flood (100,000s/s) after 20,000 events, a fraction of a second. The
totals stop what stays just under the rate before it fills the disk, and let even the
echo Loop run for about two days (32 GiB of record at ~64 bytes an event; a billion
events), a Loop of motions for months. The hot path pays one integer comparison per
event: EventLog counts the events by their sequence numbers and charges them in bulk
(`charge_events`) at the event where a charge per event would have had a limit to check
(`room`), or at one that adds bytes of its own (a failure message, a write).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

from btexec.server.flag_types import count

RATE_WINDOW_SECONDS = 2
"""The window over which `max_events_per_second` is averaged: short, so that a flood is
stopped after 20,000 events (~3 MB) at the default rate, before the records it leaves in
memory make garbage collections long enough to be seen as loop lag."""

EVENTS_PER_NODE = 5
"""Events one pass of a node may emit: SELECTED, RUNNING and its end, plus a margin for its
blackboard writes (a Task's result, a counter)."""

EVENT_RECORD_BYTES = 64
"""An event's fixed share of the record (numbers, state, batch overhead), measured on the
SQLite store at ~70 bytes per event of a Retry around a Fail; its failure message is added."""

KIB = 1024
MIB = 1024 * KIB
GIB = 1024 * MIB


@dataclass(frozen=True)
class BudgetLimits:
    """Per-execution budgets (0 = no limit); each is a `btexec serve` flag."""

    max_events: int = 1_000_000_000
    max_events_per_second: int = 10_000
    max_record_bytes: int = 32 * GIB
    max_blackboard_bytes: int = 64 * MIB


Exhausted = Callable[[str], None]
"""Called once with the reason when a budget is exceeded."""


class EventBudget:
    """The events of one execution, charged by its EventLog (in bulk: `charge_events`)."""

    __slots__ = (
        "_exhausted",
        "_max_bytes",
        "_next_check",
        "_window",
        "_window_events",
        "_window_start",
        "events",
        "exhausted",
        "limits",
        "record_bytes",
    )

    def __init__(self, limits: BudgetLimits, on_exhausted: Exhausted, nodes: int = 0) -> None:
        """`nodes`: the tree's size, whose one whole pass a rate window always allows."""
        self.limits = limits
        self._window = max(
            limits.max_events_per_second * RATE_WINDOW_SECONDS, EVENTS_PER_NODE * nodes
        )
        self._exhausted = on_exhausted
        self.events = 0
        self.record_bytes = 0
        self.exhausted = ""
        self._max_bytes = limits.max_record_bytes or sys.maxsize
        self._window_start = time.monotonic()
        self._window_events = 0  # events before the current window began
        self._next_check = self._next()

    def charge(self, failure_message: str) -> None:
        """One event: cheap unless a limit is near (then `_check` decides)."""
        self.events += 1
        self.record_bytes += EVENT_RECORD_BYTES + len(failure_message)
        if self.events >= self._next_check or self.record_bytes > self._max_bytes:
            self._check()

    def charge_write(self, size: int) -> None:
        """One blackboard write event: its key and value are part of the record too."""
        self.events += 1
        self.record_bytes += EVENT_RECORD_BYTES + size
        if self.events >= self._next_check or self.record_bytes > self._max_bytes:
            self._check()

    def charge_events(self, events: int, extra_bytes: int) -> tuple[int, int]:
        """`events` events at once, the last of them the latest, with `extra_bytes` beyond
        their EVENT_RECORD_BYTES each (messages, blackboard writes): the same as charging
        each of them in turn, when none of the others would have had a limit to check
        (`room` says when that is). Returns `room()` after them."""
        self.events += events
        self.record_bytes += EVENT_RECORD_BYTES * events + extra_bytes
        if self.events >= self._next_check or self.record_bytes > self._max_bytes:
            self._check()
        return self.room()

    def room(self) -> tuple[int, int]:
        """(events, extra): the `events`-th event from now is the first a charge per event
        would check a limit at, given no bytes beyond EVENT_RECORD_BYTES each; and any fewer
        events may add up to `extra` bytes more without one to check (EventLog charges
        when either is reached). At least 1 event: past a limit every event is checked."""
        left = self._max_bytes - self.record_bytes  # passed once an event takes it below 0
        events = max(1, min(self._next_check - self.events, left // EVENT_RECORD_BYTES + 1))
        return events, left - EVENT_RECORD_BYTES * (events - 1)

    def _next(self) -> int:
        """The event count at which a count limit must be looked at again."""
        limits = self.limits
        total = limits.max_events + 1 if limits.max_events else sys.maxsize
        if limits.max_events_per_second:
            return min(total, self._window_events + self._window + 1)
        return total

    def _check(self) -> None:
        if self.exhausted:
            return
        limits = self.limits
        if limits.max_events and self.events > limits.max_events:
            self._exhaust(
                f"the operation exceeded its budget of {limits.max_events:,} events per "
                "execution (--max-events-per-operation)"
            )
        elif limits.max_record_bytes and self.record_bytes > limits.max_record_bytes:
            self._exhaust(
                f"the operation exceeded its budget of {size_text(limits.max_record_bytes)} "
                "of record per execution (--max-record-bytes-per-operation)"
            )
        elif limits.max_events_per_second:
            window = self._window
            now = time.monotonic()
            if self.events - self._window_events > window:
                if now - self._window_start < RATE_WINDOW_SECONDS:
                    self._exhaust(
                        f"the operation exceeded its budget of "
                        f"{limits.max_events_per_second:,} events per second "
                        f"({window:,} events in {now - self._window_start:.2f} s; "
                        "--max-events-per-second)"
                    )
                    return
                self._window_start = now  # a new window begins with this event
                self._window_events = self.events - 1
        self._next_check = self._next()

    def _exhaust(self, message: str) -> None:
        self.exhausted = message
        self._exhausted(message)


def blackboard_message(limit: int, holding: int, refused: bool = False) -> str:
    """Why a blackboard write is past the budget: one the tree made, or a client's refused."""
    if refused:
        return (
            f"the write would take the operation's blackboard to {holding:,} bytes, past its "
            f"budget of {size_text(limit)} (--max-blackboard-bytes)"
        )
    return (
        f"the operation exceeded its budget of {size_text(limit)} of blackboard values "
        f"({holding:,} bytes; --max-blackboard-bytes)"
    )


def size_text(size: int) -> str:
    """4294967296 -> '4 GiB'; sizes that are not whole units stay in bytes."""
    for unit, name in ((GIB, "GiB"), (MIB, "MiB"), (KIB, "KiB")):
        if size >= unit and size % unit == 0:
            return f"{size // unit:,} {name}"
    return f"{size:,} bytes"


_SIZE_UNITS = {"": 1, "B": 1, "K": KIB, "KB": KIB, "KIB": KIB, "M": MIB, "MB": MIB}
_SIZE_UNITS |= {"MIB": MIB, "G": GIB, "GB": GIB, "GIB": GIB}


def parse_size(text: str) -> int:
    """'4GiB', '64M', '1000' -> bytes (K, M, G are 1024-based); raises ValueError."""
    stripped = text.strip().replace("_", "").replace(",", "")
    number = stripped.rstrip("kKmMgGiIbB ")
    unit = stripped[len(number) :].strip().upper()
    if unit not in _SIZE_UNITS:
        raise ValueError(f"'{text}' is not a size (bytes, or a number with K, M or G)")
    try:
        value = int(number) * _SIZE_UNITS[unit]
    except ValueError:
        raise ValueError(f"'{text}' is not a size (bytes, or a number with K, M or G)") from None
    if value < 0:
        raise ValueError(f"'{text}' is negative")
    return value


def _size_argument(text: str) -> int:
    try:
        return parse_size(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


_FLAGS: tuple[tuple[str, str, Callable[[str], int], str], ...] = (
    ("--max-events-per-operation", "max_events", count, "events one execution may emit"),
    (
        "--max-events-per-second",
        "max_events_per_second",
        count,
        f"events per second one execution may emit, on average over {RATE_WINDOW_SECONDS} s",
    ),
    (
        "--max-record-bytes-per-operation",
        "max_record_bytes",
        _size_argument,
        "estimated bytes of record one execution's events may take, e.g. 512M",
    ),
    (
        "--max-blackboard-bytes",
        "max_blackboard_bytes",
        _size_argument,
        "bytes of keys and values one operation's blackboard may hold",
    ),
)
"""(flag, BudgetLimits field, type, help): one row per budget; a size flag (_size_argument)
shows its default as a size, the others as a number."""


def add_serve_flags(serve: argparse.ArgumentParser) -> None:
    """The budget flags of `btexec serve` (each listed in --help with its default)."""
    default = BudgetLimits()
    group = serve.add_argument_group(
        "per-operation budgets",
        "Past one, the operation FAILS with reason RESOURCE_EXHAUSTED naming the flag; the "
        "executive and the other operations go on. Each counts per execution (a rerun "
        "starts afresh); 0 means no limit.",
    )
    for flag, field, kind, text in _FLAGS:
        value = getattr(default, field)
        sized = kind is _size_argument
        group.add_argument(
            flag,
            type=kind,
            default=value,
            dest=field,
            metavar="SIZE" if sized else "N",
            help=f"{text} (default {size_text(value) if sized else '%(default)s'})",
        )


def budget_limits(args: argparse.Namespace) -> BudgetLimits:
    return BudgetLimits(**{field: getattr(args, field) for _, field, _, _ in _FLAGS})

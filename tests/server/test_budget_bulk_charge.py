"""EventLog charges its budget in bulk (events.py, EventBudget.charge_events): every limit is
checked at the very events, with the very counts, where charging each event in turn
(EventBudget.charge / charge_write) checks it, so a budget runs out where it always did.

Random mixes of node events (some with failure messages), node starts (two events in one
call), blackboard writes and operation events run through a log with a budget and, event by
event, through a reference budget of the same limits, under one fake clock (the rate
window); every `_check` of both (events, record bytes, time) and every exhaustion must be
the same. A log that charged one event late would be caught.
"""

from __future__ import annotations

import random
from types import SimpleNamespace

import pytest
from btexec.server import budget as budget_module
from btexec.server.budget import BudgetLimits, EventBudget
from btexec.server.events import EventLog

Check = tuple[int, int, float]


class Watched(EventBudget):
    """A budget that notes each of its limit checks."""

    def __init__(self, limits: BudgetLimits, clock: list[float], nodes: int) -> None:
        self.checks: list[Check] = []
        self.reasons: list[tuple[int, str]] = []
        self.clock = clock
        super().__init__(limits, lambda why: self.reasons.append((self.events, why)), nodes)

    def _check(self) -> None:
        self.checks.append((self.events, self.record_bytes, self.clock[0]))
        super()._check()


LIMITS = [
    BudgetLimits(max_events=333, max_events_per_second=0, max_record_bytes=0),
    BudgetLimits(max_events=0, max_events_per_second=10, max_record_bytes=0),
    BudgetLimits(max_events=0, max_events_per_second=27, max_record_bytes=0),
    BudgetLimits(max_events=0, max_events_per_second=0, max_record_bytes=300_000),
    BudgetLimits(max_events=1700, max_events_per_second=40, max_record_bytes=500_000),
    BudgetLimits(max_events=0, max_events_per_second=0, max_record_bytes=0),
]


def _run(
    seed: int, limits: BudgetLimits, monkeypatch: pytest.MonkeyPatch
) -> tuple[Watched, Watched]:
    """(the log's budget, the reference) after the same 1,500 random calls."""
    clock = [1000.0]
    monkeypatch.setattr(budget_module, "time", SimpleNamespace(monotonic=lambda: clock[0]))
    rng = random.Random(seed)
    nodes = rng.choice([0, 40])
    log = EventLog("operations/bulk")
    for _ in range(rng.randrange(3)):  # events before the budget is set count for nothing
        log.emit(1, "t", 1, "n", 0, 1)
    charged, reference = Watched(limits, clock, nodes), Watched(limits, clock, nodes)
    log.budget = charged
    for _ in range(1500):
        clock[0] += rng.choice([0.0] * 8 + [0.001, 0.5])
        kind = rng.random()
        message = "m" * rng.randrange(1, 300) if rng.random() < 0.1 else ""
        if kind < 0.4:
            log.node_event(1, "t", 2, "n", 1, 2, 0, message)
            reference.charge(message)
        elif kind < 0.7:
            log.node_started(1, "t", 3, "n", 0)
            reference.charge("")
            reference.charge("")
        elif kind < 0.95:
            size = rng.choice([0, 3, 40, 700, 5000])
            log.emit_write("k", "url", b"v", size, "t", 4, "n")
            reference.charge_write(size)
        elif kind < 0.99:
            log.emit(1, "", 0, "", 0, 0, 0, message, operation_state=2)
            reference.charge(message)
        else:  # a failed write: the uncommitted events are dropped and renumbered
            log.committed(max(0, log.last_sequence - rng.randrange(5)))
            log.break_record("the store failed")
    return charged, reference


@pytest.mark.parametrize(
    "limits", LIMITS, ids=["events", "rate", "rate_near", "bytes", "all", "none"]
)
async def test_bulk_charges_check_where_charges_per_event_do(
    limits: BudgetLimits, monkeypatch: pytest.MonkeyPatch
) -> None:
    exhausted = 0
    for seed in range(6):
        charged, reference = _run(seed, limits, monkeypatch)
        assert charged.checks == reference.checks, f"seed {seed}"
        assert charged.reasons == reference.reasons, f"seed {seed}"
        exhausted += bool(reference.reasons)
    if limits != LIMITS[-1]:
        assert exhausted > 0  # the limits are within reach: the comparison covers running out


async def test_a_charge_one_event_late_is_caught(monkeypatch: pytest.MonkeyPatch) -> None:
    """The comparison sees a log that learns its next charge one event too late."""
    room = EventBudget.room

    def late(self: EventBudget) -> tuple[int, int]:
        events, extra = room(self)
        return events + 1, extra

    monkeypatch.setattr(EventBudget, "room", late)
    charged, reference = _run(0, LIMITS[0], monkeypatch)
    assert charged.checks != reference.checks

"""The run-time cost meter: every evaluation pays for the work it does and the sizes it builds.

Why: a comprehension-step budget alone does not bound the work done inside each step
(``L.map(x, L.map(y, L + L))`` builds 16 million list slots in 40,000 steps). The meter charges
in *cost units*, one unit being about one parse-tree node evaluated or one list element (or 8
characters of text) copied, traversed or compared; the figures are in ``limits.py``.

What is charged (see the callers):

* each evaluation: the nodes of the expression; each comprehension step: the nodes of its body;
* ``+`` of lists, strings and bytes: the size of the result, *before* it is built;
* ``==``/``!=``, ``in``, ordering of text, ``contains``/``startsWith``/``endsWith``/``matches``,
  ``string()``/``bytes()``, ``min()``: the sizes they traverse.

An evaluation holds one :class:`Meter`; functions reach it through :func:`charge` (a
thread-local, because expressions are also compiled and evaluated on other threads).
A meter of a long evaluation (``paced=True``: run in slices, ``slicing.py``) pauses every
:data:`CHECK_EVERY` units, so the loop keeps answering, and checks its deadline and
cancellation.
"""

from __future__ import annotations

import threading
import time
from typing import Any

from btexec.server.cel.errors import CelCostError
from btexec.server.cel.pacing import pause

CHECK_EVERY = 200
"""Units between a paced meter's pauses and checks of its deadline (about 0.2 ms)."""

TEXT_UNIT = 8
"""Characters (or bytes) of text that cost one unit, like one list element (8 bytes)."""


def number(value: float) -> str:
    """A limit or estimate as a person reads it: ``20000``, ``1e6``, ``3.2e9``."""
    if value < 100_000:
        return f"{value:.0f}"
    mantissa, exponent = f"{value:.2e}".split("e")
    mantissa = mantissa.rstrip("0").removesuffix(".")
    return f"{mantissa}e{int(exponent)}"


class Meter:
    """The cost left to one evaluation; ``charge`` raises :class:`CelCostError` past it."""

    __slots__ = ("cancelled", "deadline", "label", "limit", "next_check", "paced", "remaining")

    def __init__(
        self, limit: int, label: str, *, deadline: float | None = None, paced: bool = False
    ) -> None:
        self.limit = limit
        self.label = label  # the limit's name, as errors and flags say it
        self.remaining = limit
        self.deadline = deadline  # time.monotonic() value, or None
        self.paced = paced  # pauses at each check (pacing.pause)
        self.cancelled = False
        self.next_check = limit - CHECK_EVERY if paced else 0

    @property
    def spent(self) -> int:
        return self.limit - self.remaining

    def charge(self, units: int) -> None:
        self.remaining -= units
        if self.remaining < self.next_check:
            self._check()

    def _check(self) -> None:
        if self.remaining < 0:
            raise CelCostError(
                f"CEL evaluation cost exceeds the limit {number(self.limit)} ({self.label})",
                self.label,
                self,
            )
        if not self.paced:
            return
        self.next_check = max(self.remaining - CHECK_EVERY, 0)
        pause()  # the loop's turn
        if self.cancelled:
            raise CelCostError("CEL evaluation cancelled", "cancelled", self)
        if self.deadline is not None and time.monotonic() > self.deadline:
            raise CelCostError(
                "CEL evaluation took longer than its deadline (cel evaluation deadline)",
                "cel evaluation deadline",
                self,
            )


class _Unmetered(Meter):
    """Outside any evaluation (compile-time literal building): charges nothing."""

    def charge(self, units: int) -> None:
        return None


class _Current(threading.local):
    meter: Meter = _Unmetered(0, "unmetered")


_CURRENT = _Current()


def charge(units: int) -> None:
    """Charges the evaluation running on this thread."""
    _CURRENT.meter.charge(units)


def current() -> Meter:
    """This thread's current meter."""
    return _CURRENT.meter


def install(meter: Meter) -> Meter:
    """Makes ``meter`` this thread's current one; returns the previous (to restore)."""
    previous = _CURRENT.meter
    _CURRENT.meter = meter
    return previous


def size(value: Any) -> int:
    """What traversing or copying ``value`` costs: elements, entries or text units (>= 1)."""
    if isinstance(value, str | bytes):
        return len(value) // TEXT_UNIT + 1
    if isinstance(value, list | dict):
        return len(value) + 1
    return 1


def charge_deep(meter: Meter, value: Any) -> None:
    """Charges ``meter`` for visiting every element of ``value``, nested ones included.

    For work that converts a value element by element (a message literal's fields become a
    protobuf message and back): one unit an element, plus the text units of strings.
    """
    stack = [value]
    while stack:
        item = stack.pop()
        if isinstance(item, str | bytes):
            meter.charge(len(item) // TEXT_UNIT + 1)
        elif isinstance(item, list):
            meter.charge(1)
            stack.extend(item)
        elif isinstance(item, dict):
            meter.charge(1)
            stack.extend(item.keys())
            stack.extend(item.values())
        else:
            meter.charge(1)

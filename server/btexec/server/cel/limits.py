"""btexec's bounds on CEL: expression size and nesting, comprehension steps, cost.

Cost units (``cost.py``): about one parse-tree node evaluated, or one list element (8
characters of text) built, copied, traversed or compared. Measured on this 2-core machine,
one unit takes 0.3 to 3 µs of celpy's interpreter, so :data:`INLINE_COST` is at most a few
milliseconds on the event loop, and :data:`MAX_COST` a few seconds in slices (``slicing.py``).
"""

from __future__ import annotations

MAX_EXPRESSION_LENGTH = 4096
"""Longest expression text accepted (characters); conditions are one-liners."""

MAX_NESTING_DEPTH = 400
"""Deepest (compacted) parse tree accepted; keeps evaluation well inside the recursion limit."""

MAX_COMPREHENSION_STEPS = 100_000
"""Most comprehension (all/exists/map/filter ...) iterations one evaluation may take, nested
ones included; bounds ``l.all(a, l.all(b, l.all(c, ...)))`` over long lists."""

MAX_COST = 1_000_000
"""Default cost limit of one evaluation ("cel max cost", ``btexec serve --max-cel-cost``).
An expression whose compile-time estimate is over it is refused; one that goes over it while
running fails. Like cel-go's per-call limit; cel-go's units are similar but Go is ~100x faster,
which is why evaluations past :data:`INLINE_COST` run in slices."""

INLINE_COST = 2_000
"""Units an evaluation may spend on the caller's thread ("cel inline cost"). Conditions and the
Evaluate RPC then continue in slices, the loop running between them (up to the max cost); a
synchronous ``evaluate`` (run on the event loop by its caller) fails past it instead."""

EVALUATION_DEADLINE = 10.0
"""Seconds one sliced evaluation may take ("cel evaluation deadline"): a safety
net behind the cost limit for a machine that is far slower than measured."""

_max_cost = MAX_COST


def max_cost() -> int:
    """The cost limit in force (this process)."""
    return _max_cost


def set_max_cost(units: int) -> None:
    """Sets the cost limit for expressions compiled and evaluated from now on (serve's flag)."""
    global _max_cost
    if units < INLINE_COST:
        raise ValueError(f"the CEL cost limit must be at least {INLINE_COST}, not {units}")
    _max_cost = units

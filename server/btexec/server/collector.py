"""The garbage collector's settings for a long-running executive.

What start-up loaded (modules, descriptors, the CEL grammar) never becomes garbage; left to
the collector, each full collection walks it all while holding the loop (~50 ms here), so it
is frozen once start-up is done (cli._settle). The young generation's threshold is raised from
CPython's 700 to 10,000 allocations: every node state change allocates an event and its
record copy, so at 700 a 10,000-node run spent 11-22% of its time in the collector, and
under the 30 x 1 load (bench/load.py) the executive ran ~500 young and ~45 middle collections
in 15 s, the middle ones up to 22 ms each. A young collection of 10,000 objects takes about a
millisecond, far inside the 50 ms the loop may be held.

What the raise delays is garbage in cycles that outlived a young collection: the older
generations are collected ten times less often. The one such cycle that was large, a refused
call's (its request held by its abort's frames), is cut where it forms (security/audit.py
`_let_go`), so a refused 50,001-node tree is freed at once (test_limits.py).
"""

from __future__ import annotations

import gc

YOUNG_THRESHOLD = 10_000
"""Allocations (net of frees) between young-generation collections (CPython's default: 700)."""


def settle() -> None:
    """Freeze what is loaded and set the thresholds: once, before the executive serves."""
    gc.freeze()
    _, middle, old = gc.get_threshold()
    gc.set_threshold(YOUNG_THRESHOLD, middle, old)

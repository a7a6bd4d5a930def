"""The garbage collector's settings for a long-running executive.

What start-up loaded (modules, descriptors, the CEL grammar) never becomes garbage; left to
the collector, each full collection walks it all while holding the loop (~50 ms here), so it
is frozen once start-up is done (cli._settle). The thresholds stay CPython's (700, 10, 10).

Measured and not adopted: a young threshold of 10,000. Every node state change allocates an
event, so at 700 a 10,000-node run spends 11-22% of its time in the collector, and the raise
read control_flow 0.80 -> 0.68 and control_flow_small 0.92 -> 0.84 (bench/control_flow.py).
But under bench/load.py's 30 x 10 load a young collection then took up to 14-33 ms (700: up to
5 ms) and the p99 latency of seven 15 s runs was 124-500 ms (median 311) against 143-201 ms
(median 174) for six at 700, alternated on a loaded machine. The fan-out is what a cell
watches, so the executive and the bench both keep 700.

It also needs the refused call's cycle (cli._settle) collected some other way: at 10,000 three
refused 50,001-node trees left +31-34 MB (tests/integration/test_limits.py). Cutting that
cycle where it forms (clearing the abort's traceback in the audit interceptor) was tried: at
700 it made the same test's growth worse (+6-15 MB against +2-5 MB), so it was not kept.
"""

from __future__ import annotations

import gc


def settle() -> None:
    """Freeze what is loaded: once, before the executive serves (and in bench/control_flow.py,
    which measures what the executive runs)."""
    gc.freeze()

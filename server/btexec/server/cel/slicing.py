"""Slicing: long CEL work runs on the event loop thread in slices of a few milliseconds.

Why not a thread: on this 2-core machine under load, a CPU-bound Python thread beside the loop
made the loop wait 100-200 ms for the GIL and the CPU (measured while a 2.4 KB expression was
parsed off the loop), even when the thread released the GIL every 0.2 ms. A slice on the loop's
own thread needs no GIL hand-over: the work runs in a greenlet that switches back to the loop
whenever :func:`pacing.pause` finds its slice used up, and the loop runs everything else that
is due before the next slice. (greenlet: the well-kept C extension behind gevent and
SQLAlchemy's asyncio support; it switches whole Python stacks, so celpy's and lark's recursive
code needs no change.)

``await sliced(function, *args)`` returns ``function(*args)`` or raises its exception. If the
awaiting task is cancelled, the work is abandoned (``GreenletExit`` unwinds its stack).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from typing import Any, TypeVar

import greenlet
from btexec.server.cel import cost
from btexec.server.cel.pacing import Slice, collector_paused

T = TypeVar("T")

SLICE = 0.002
"""Seconds of work per slice before the loop gets its turn."""


async def sliced(function: Callable[..., T], *args: Any) -> T:
    """``function(*args)`` in slices on this loop; see the module docstring."""
    with collector_paused():  # a collection cannot be sliced (pacing.py)
        return await _sliced(function, *args)


async def _sliced(function: Callable[..., T], *args: Any) -> T:
    work = Slice(function)
    meter: cost.Meter | None = None  # the work's current meter, kept while it is paused
    resume_args: tuple[Any, ...] = args
    while True:
        outer = cost.current()
        if meter is not None:
            cost.install(meter)
        work.deadline = time.perf_counter() + SLICE
        try:
            result: T = work.switch(*resume_args)  # what `function` returned, once dead
        finally:
            meter = cost.install(outer)  # the loop's own evaluations see their own meters
        if work.dead:
            return result
        resume_args = ()
        try:
            await asyncio.sleep(0)  # everything else that is due runs now
        except BaseException:
            outer = cost.current()
            try:
                work.throw(greenlet.GreenletExit)  # unwind it (its finally blocks run)
            finally:
                cost.install(outer)
            raise

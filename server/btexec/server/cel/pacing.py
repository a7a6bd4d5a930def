"""Pacing: long CEL work pauses often, so the event loop keeps answering.

Where the work runs decides what a pause is:

* in a :class:`Slice` (``slicing.py``: on the loop's thread): when its slice of a few
  milliseconds is used up, switch back to the loop, which resumes it later;
* on another thread (CreateOperation compiles in ``asyncio.to_thread``): release the GIL for
  a moment (``time.sleep(0)``). A CPU-bound thread otherwise holds it for the whole switch
  interval (5 ms) each time; releasing it every ~0.2 ms cut the loop's lag from 99 ms to 5 ms
  in a probe here, although under heavy load it still waited up to ~200 ms (why slices exist);
* on the loop's thread outside a slice (the short inline evaluations): nothing.

Parsing, the compile passes over the parse tree and the metered evaluations pause.

And while such work runs, the cyclic garbage collector waits (:func:`collector_paused`): a
collection cannot be interrupted, and while lark held a 4 KB expression's parse state, single
collections took up to 380 ms (one token's step: 379 ms with the collector, 35 ms without).
CEL values hold no reference cycles, so nothing waits for the collector but the collector.
"""

from __future__ import annotations

import contextlib
import gc
import sys
import threading
import time
from collections.abc import Iterable, Iterator
from typing import Any, TypeVar

import greenlet

T = TypeVar("T")

EVERY = 32
"""Items (tree nodes) between two pauses: ~0.05-0.3 ms of work."""

_MAIN_THREAD = threading.main_thread().ident  # where the executive's event loop runs


class Slice(greenlet.greenlet):  # type: ignore[misc]  # greenlet ships no types: Any
    """A greenlet running sliced work on the loop's thread; ``deadline`` ends its slice."""

    deadline = 0.0


def in_slice() -> bool:
    """Whether this runs in a :class:`Slice` (where :func:`pause` lets the loop run)."""
    return isinstance(greenlet.getcurrent(), Slice)


def must_slice() -> bool:
    """Whether long work here would hold the event loop: on the loop's thread, outside a
    :class:`Slice` (where :func:`pause` cannot give the loop its turn)."""
    return threading.get_ident() == _MAIN_THREAD and not isinstance(greenlet.getcurrent(), Slice)


def pause() -> None:
    """Lets the event loop run, if this work could be holding it up (see the docstring)."""
    current = greenlet.getcurrent()
    if isinstance(current, Slice):
        if time.perf_counter() >= current.deadline:
            current.parent.switch()
    elif threading.get_ident() != _MAIN_THREAD:
        time.sleep(0)


_collector_lock = threading.Lock()
_collector_holds = 0  # works running with the collector paused
_collector_was_enabled = False


@contextlib.contextmanager
def collector_paused() -> Iterator[None]:
    """No cyclic garbage collection until the last of the works inside this ends."""
    global _collector_holds, _collector_was_enabled
    with _collector_lock:
        if _collector_holds == 0:
            _collector_was_enabled = gc.isenabled()
            gc.disable()
        _collector_holds += 1
    try:
        yield
    finally:
        with _collector_lock:
            _collector_holds -= 1
            if _collector_holds == 0 and _collector_was_enabled:
                gc.enable()


FREE_EVERY = 4096
"""List elements freed between two pauses by :func:`free_paced` (~0.3-1 ms)."""


def free_paced(box: list[Any], held_elsewhere: int = 0) -> None:
    """Empties ``box``; a list in it that nothing else holds (``held_elsewhere``: references
    the caller knows of and keeps) is freed in steps, pausing between them.

    Why: freeing a 350,000-element CEL list at once held the loop 30-40 ms. Only references
    are dropped, so elements held elsewhere live on; a list held elsewhere is left whole.
    """
    while box:
        value = box.pop()
        # 2: this frame's reference and getrefcount's argument
        if not isinstance(value, list) or sys.getrefcount(value) > 2 + held_elsewhere:
            continue
        while len(value) > FREE_EVERY:
            del value[-FREE_EVERY:]
            pause()


def paced(items: Iterable[T], every: int = EVERY) -> Iterator[T]:
    """``items``, pausing after every ``every`` of them."""
    count = 0
    for item in items:
        count += 1
        if count >= every:
            count = 0
            pause()
        yield item

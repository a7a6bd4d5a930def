"""Give freed heap memory back to the system after building or refusing a large tree.

Compiling a tree of 100,000 nodes allocates and frees hundreds of megabytes of small
objects (paths, wrappers, the refused parts); glibc keeps the freed pages, so the
executive's RSS stayed tens of megabytes higher after every large tree, refused or not.
malloc_trim returns them. Elsewhere (no glibc) this does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
from collections.abc import Callable

LARGE_TREE_NODES = 10_000  # below this, what a compile frees is not worth a trim


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        return getattr(ctypes.CDLL(name), "malloc_trim", None)
    except OSError:
        return None


def release_free_memory() -> None:
    """Return free heap pages to the system (a few milliseconds; call off the event loop)."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)

"""The CEL worker: one daemon thread where costly evaluations run, off the event loop.

Why a thread of its own rather than asyncio's default executor: an evaluation is CPU-bound
Python, so more threads would not make it faster (one GIL), and a daemon thread never holds up
the executive's exit. The evaluation's meter yields the GIL every few hundred units
(``cost.CHECK_EVERY``), so the loop keeps answering while the worker computes; the meter also
stops the evaluation at its deadline or when the awaiting task is cancelled.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import queue
import threading
import time
from collections.abc import Callable
from typing import Any

from btexec.server.cel.cost import Meter
from btexec.server.cel.limits import EVALUATION_DEADLINE

Job = Callable[[Meter], Any]

_jobs: queue.SimpleQueue[tuple[Job, Meter, concurrent.futures.Future[Any]]] = queue.SimpleQueue()
_started = threading.Lock()
_thread: threading.Thread | None = None


def _serve() -> None:
    while True:
        job, meter, future = _jobs.get()
        if not future.set_running_or_notify_cancel() or meter.cancelled:
            continue
        meter.deadline = time.monotonic() + EVALUATION_DEADLINE  # from its start, not queueing
        try:
            future.set_result(job(meter))
        except BaseException as error:  # handed to the awaiting task, which re-raises it
            future.set_exception(error)


def _ensure_started() -> None:
    global _thread
    with _started:
        if _thread is None or not _thread.is_alive():
            _thread = threading.Thread(target=_serve, name="btexec-cel", daemon=True)
            _thread.start()


async def run(job: Job, limit: int, label: str) -> Any:
    """Runs ``job(meter)`` on the worker with a fresh worker meter of ``limit`` units."""
    meter = Meter(limit, label, worker=True)
    future: concurrent.futures.Future[Any] = concurrent.futures.Future()
    _ensure_started()
    _jobs.put((job, meter, future))
    try:
        return await asyncio.wrap_future(future)
    except asyncio.CancelledError:
        meter.cancelled = True  # the worker stops at its next check
        raise

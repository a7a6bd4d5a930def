"""What the store writer's thread tells the loop (store/writer.py `_LoopCalls`): every call, in
the order told, with one wake-up of the loop for all told before it runs them, and a call that
raises does not stop the ones after it."""

from __future__ import annotations

import asyncio
import threading
from typing import Any

import pytest
from btexec.server.store.writer import _LoopCalls


async def test_calls_told_meanwhile_run_in_order_after_one_wake_up(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    loop = asyncio.get_running_loop()
    wakes: list[object] = []
    real = loop.call_soon_threadsafe

    def counting(callback: Any, *args: Any) -> Any:
        wakes.append(callback)
        return real(callback, *args)

    monkeypatch.setattr(loop, "call_soon_threadsafe", counting)
    failures: list[dict[str, Any]] = []
    loop.set_exception_handler(lambda _, context: failures.append(context))
    tell = _LoopCalls(loop)
    ran: list[int] = []
    done = asyncio.Event()

    def writer_thread() -> None:
        tell(ran.append, 1)
        tell(lambda: 1 / 0)
        tell(ran.append, 2)
        tell(done.set)

    thread = threading.Thread(target=writer_thread)
    thread.start()
    thread.join()  # on purpose, the loop runs nothing meanwhile: all four wait for it
    await asyncio.wait_for(done.wait(), 10)
    assert ran == [1, 2]
    assert len(wakes) == 1
    assert len(failures) == 1 and isinstance(failures[0]["exception"], ZeroDivisionError)

    done.clear()
    thread = threading.Thread(target=lambda: (tell(ran.append, 3), tell(done.set)))
    thread.start()
    thread.join()
    await asyncio.wait_for(done.wait(), 10)
    assert ran == [1, 2, 3]
    assert len(wakes) == 2  # once the loop has run them, the next call wakes it again

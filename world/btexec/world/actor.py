"""The one thread that owns the PyBullet client, fed by a command queue.

The asyncio loop never calls PyBullet: it queues a command and awaits a future. Quick commands
run as soon as the thread reaches them. A motion (a generator from Scene) is advanced one chunk
of steps per turn, and queued commands are served between chunks, so reading inputs or poses
while the arm moves answers within about a chunk (about a millisecond). One motion at a time:
a second one is refused, not queued, because two moves fighting over one arm is a tree bug the
author should hear about. Cancelling the awaiting task stops the motion at the next chunk.

`stepSimulation` holds the GIL, so the thread gives isolation rather than parallelism; it
sleeps(0) after every chunk so the event loop gets the GIL back promptly.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import inspect
import queue
import threading
import time
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from typing import Any, TypeVar, cast

from btexec.world.errors import ErrorKind, WorldError
from btexec.world.scene import STEP_HZ, Scene

T = TypeVar("T")


@dataclass(eq=False)
class _Command:
    fn: Callable[[Scene], Any]
    label: str
    future: concurrent.futures.Future[Any] = field(default_factory=concurrent.futures.Future)
    cancel: threading.Event = field(default_factory=threading.Event)
    motion: bool = False
    resets: bool = False


@dataclass(eq=False)
class _Active:
    command: _Command
    motion: Generator[None, None, Any]
    start_step: int
    start_wall: float


_STOP = object()


class WorldActor:
    """Owns a Scene on its own thread; every call goes through `call` (async) or `call_sync`.

    realtime_factor > 0 paces motions to that multiple of real time (1.0 = real time); 0 runs
    them as fast as the physics goes.
    """

    def __init__(self, seed: int = 0, realtime_factor: float = 0.0) -> None:
        if realtime_factor < 0:
            raise ValueError(f"realtime_factor must be >= 0, got {realtime_factor}")
        self.seed = seed
        self.realtime_factor = realtime_factor
        self._queue: queue.SimpleQueue[_Command | object] = queue.SimpleQueue()
        self._ready: concurrent.futures.Future[None] = concurrent.futures.Future()
        self._thread = threading.Thread(target=self._run, name="btexec-world", daemon=True)
        self._closed = False
        self._started = False

    # ----------------------------------------------------------------- life cycle

    def start(self, timeout: float = 30.0) -> None:
        """Start the thread and wait until the scene is built."""
        if not self._started:
            self._started = True
            self._thread.start()
        self._ready.result(timeout)

    async def start_async(self) -> None:
        if not self._started:
            self._started = True
            self._thread.start()
        await asyncio.wrap_future(self._ready)

    def close(self, timeout: float = 10.0) -> None:
        """Stop the thread (cancelling any motion) and disconnect PyBullet."""
        if self._closed:
            return
        self._closed = True
        if self._started:
            self._queue.put(_STOP)
            self._thread.join(timeout)

    async def close_async(self) -> None:
        await asyncio.to_thread(self.close)

    # ----------------------------------------------------------------- calls

    def _submit(
        self, fn: Callable[[Scene], Any], label: str, motion: bool, resets: bool
    ) -> _Command:
        if self._closed:
            raise WorldError(ErrorKind.UNAVAILABLE, "the world is closed")
        command = _Command(fn, label, motion=motion, resets=resets)
        self._queue.put(command)
        return command

    async def call(
        self,
        fn: Callable[[Scene], T | Generator[None, None, T]],
        label: str,
        motion: bool = False,
        resets: bool = False,
    ) -> T:
        """Run fn(scene) on the world thread; if it returns a motion, run that to its end.

        label names the call in errors ("move the robot"). motion=True declares that fn starts
        a motion, so it is refused up front while another one runs; resets=True interrupts a
        running motion instead. Cancelling the awaiting task cancels the command, or stops its
        motion at the next chunk (the arm then holds where it is)."""
        command = self._submit(fn, label, motion, resets)
        try:
            return await asyncio.wrap_future(command.future)  # type: ignore[no-any-return]
        except asyncio.CancelledError:
            command.cancel.set()
            command.future.cancel()
            raise

    def call_sync(
        self,
        fn: Callable[[Scene], T | Generator[None, None, T]],
        label: str,
        motion: bool = False,
        resets: bool = False,
        timeout: float | None = 60.0,
    ) -> T:
        """`call` for synchronous callers (tests, benchmarks); never from the event loop."""
        command = self._submit(fn, label, motion, resets)
        return command.future.result(timeout)  # type: ignore[no-any-return]

    # ----------------------------------------------------------------- the thread

    def _run(self) -> None:
        try:
            scene = Scene(self.seed)
        except BaseException as error:
            self._ready.set_exception(error)
            return
        self._ready.set_result(None)
        active: _Active | None = None
        try:
            while True:
                item = self._next(active, scene)
                if item is _STOP:
                    break
                if isinstance(item, _Command):
                    active = self._handle(item, active, scene)
                    continue  # serve everything queued before the next chunk
                if active is not None:
                    active = self._advance(active)
                    time.sleep(0)
        finally:
            if active is not None:
                self._finish(active, WorldError(ErrorKind.UNAVAILABLE, "the world shut down"))
            self._drain_after_stop()
            scene.close()

    def _next(self, active: _Active | None, scene: Scene) -> _Command | object | None:
        """The next queued command; None means: advance the active motion now."""
        if active is None:
            return self._queue.get()
        timeout = 0.0
        if self.realtime_factor > 0:
            sim = (scene.step_count - active.start_step) / STEP_HZ
            due = active.start_wall + sim / self.realtime_factor
            timeout = due - time.perf_counter()
        try:
            if timeout > 0:
                return self._queue.get(timeout=timeout)
            return self._queue.get_nowait()
        except queue.Empty:
            return None

    def _handle(self, command: _Command, active: _Active | None, scene: Scene) -> _Active | None:
        if not command.future.set_running_or_notify_cancel():
            return active
        if command.resets and active is not None:
            self._finish(
                active,
                WorldError(
                    ErrorKind.ABORTED,
                    f"{active.command.label} was interrupted by {command.label}",
                ),
            )
            active = None
        if command.motion and active is not None:
            command.future.set_exception(
                WorldError(
                    ErrorKind.FAILED_PRECONDITION,
                    f"cannot {command.label}: the world is busy with {active.command.label};"
                    " wait for it to finish or cancel it",
                )
            )
            return active
        try:
            result = command.fn(scene)
        except BaseException as error:
            command.future.set_exception(error)
            return active
        if not inspect.isgenerator(result):
            command.future.set_result(result)
            return active
        if active is not None:  # an undeclared motion while another runs
            result.close()
            command.future.set_exception(
                WorldError(ErrorKind.FAILED_PRECONDITION, f"cannot {command.label}: world busy")
            )
            return active
        motion = cast(Generator[None, None, Any], result)
        return _Active(command, motion, scene.step_count, time.perf_counter())

    def _advance(self, active: _Active) -> _Active | None:
        command = active.command
        if command.cancel.is_set():
            self._finish(active, WorldError(ErrorKind.CANCELLED, f"{command.label} was cancelled"))
            return None
        try:
            next(active.motion)
        except StopIteration as stop:
            command.future.set_result(stop.value)
            return None
        except BaseException as error:
            command.future.set_exception(error)
            return None
        return active

    @staticmethod
    def _finish(active: _Active, error: WorldError) -> None:
        active.motion.close()
        if not active.command.future.done():
            active.command.future.set_exception(error)

    def _drain_after_stop(self) -> None:
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if isinstance(item, _Command) and item.future.set_running_or_notify_cancel():
                item.future.set_exception(WorldError(ErrorKind.UNAVAILABLE, "the world is closed"))

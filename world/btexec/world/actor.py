"""The one thread that owns the PyBullet client, fed by a command queue.

The asyncio loop never calls PyBullet: it queues a command and awaits a future. Quick commands
run as soon as the thread reaches them. A motion (a generator from Scene) is advanced one chunk
of steps per turn, and queued commands are served between chunks, so reading inputs or poses
while the arm moves answers within about a chunk (about a millisecond). One motion at a time:
a second one waits up to BUSY_GRACE for the first to end, then is refused, because two moves
fighting over one arm is a tree bug the author should hear about. Cancelling the awaiting
task stops the motion at the next chunk.

`stepSimulation` holds the GIL, so the thread gives isolation rather than parallelism; it
sleeps(0) after every chunk so the event loop gets the GIL back promptly.
"""

from __future__ import annotations

import asyncio
import collections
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

# How long a motion that arrives while another runs waits before it is refused (s).
BUSY_GRACE = 0.5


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
    them as fast as the physics goes. busy_grace is how long (s) a motion that arrives while
    another runs waits for it to end before being refused.
    """

    def __init__(
        self, seed: int = 0, realtime_factor: float = 0.0, busy_grace: float = BUSY_GRACE
    ) -> None:
        if realtime_factor < 0:
            raise ValueError(f"realtime_factor must be >= 0, got {realtime_factor}")
        if busy_grace < 0:
            raise ValueError(f"busy_grace must be >= 0, got {busy_grace}")
        self.seed = seed
        self.realtime_factor = realtime_factor
        self.busy_grace = busy_grace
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

    async def _await(self, command: _Command) -> Any:
        try:
            return await asyncio.wrap_future(command.future)
        except asyncio.CancelledError:
            command.cancel.set()
            command.future.cancel()
            raise

    async def call(self, fn: Callable[[Scene], T], label: str, resets: bool = False) -> T:
        """Run a quick fn(scene) on the world thread, between motion chunks.

        label names the call in errors ("reset the world"); resets=True ends a running motion
        first (it fails ABORTED). Cancelling the awaiting task drops the command if it has
        not run yet."""
        return cast(T, await self._await(self._submit(fn, label, False, resets)))

    async def run_motion(self, fn: Callable[[Scene], Generator[None, None, T]], label: str) -> T:
        """Start the motion fn(scene) returns (fn validates eagerly) and run it to its end.

        One motion at a time: while another runs this waits up to busy_grace, then fails
        FAILED_PRECONDITION. Cancelling the awaiting task stops the motion at the next chunk;
        the arm then holds where it is."""
        return cast(T, await self._await(self._submit(fn, label, True, False)))

    def call_sync(self, fn: Callable[[Scene], T], label: str, timeout: float | None = 60.0) -> T:
        """`call` for synchronous callers (tests, benchmarks); never from the event loop."""
        return cast(T, self._submit(fn, label, False, False).future.result(timeout))

    def run_motion_sync(
        self,
        fn: Callable[[Scene], Generator[None, None, T]],
        label: str,
        timeout: float | None = 60.0,
    ) -> T:
        """`run_motion` for synchronous callers (tests, benchmarks)."""
        return cast(T, self._submit(fn, label, True, False).future.result(timeout))

    # ----------------------------------------------------------------- the thread
    # Everything below runs on the world thread only.

    def _run(self) -> None:
        try:
            scene = Scene(self.seed)
        except BaseException as error:
            self._ready.set_exception(error)
            return
        self._ready.set_result(None)
        self._active: _Active | None = None
        self._parked: collections.deque[tuple[_Command, float]] = collections.deque()
        try:
            while True:
                if self._active is None and self._parked:
                    self._start(self._parked.popleft()[0], scene)
                    continue
                item = self._next(scene)
                if item is _STOP:
                    break
                if isinstance(item, _Command):
                    self._handle(item, scene)
                    continue  # serve everything queued before the next chunk
                if self._active is not None:
                    self._advance(self._active, scene)
                    self._expire_parked()
                    time.sleep(0)
        finally:
            self._fail_all(WorldError(ErrorKind.UNAVAILABLE, "the world shut down"))
            self._drain_after_stop()
            scene.close()

    def _next(self, scene: Scene) -> _Command | object | None:
        """The next queued command; None means: advance the active motion now."""
        active = self._active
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

    def _handle(self, command: _Command, scene: Scene) -> None:
        if not command.future.set_running_or_notify_cancel():
            return
        active = self._active
        if command.resets:
            self._fail_all(
                WorldError(ErrorKind.ABORTED, "{label} was interrupted by " + command.label)
            )
        elif command.motion and active is not None:
            if active.command.cancel.is_set():
                # Its caller has gone: end it now so the new motion is not refused.
                self._finish(active, self._cancelled(active.command))
            else:
                # The running motion may be about to end (or be cancelled by a caller whose
                # cancellation is still on its way): wait a little before refusing.
                self._parked.append((command, time.perf_counter() + self.busy_grace))
                return
        self._start(command, scene)

    def _start(self, command: _Command, scene: Scene) -> None:
        if command.cancel.is_set():
            command.future.set_exception(self._cancelled(command))
            return
        started = time.perf_counter()
        try:
            result = command.fn(scene)
        except BaseException as error:
            command.future.set_exception(error)
            return
        finally:
            if not command.resets:  # a reset zeroes the counter itself
                scene.busy_seconds += time.perf_counter() - started
        if not inspect.isgenerator(result):
            command.future.set_result(result)
            return
        if self._active is not None:  # an undeclared motion while another runs
            result.close()
            command.future.set_exception(self._busy(command, self._active))
            return
        motion = cast(Generator[None, None, Any], result)
        self._active = _Active(command, motion, scene.step_count, time.perf_counter())

    def _advance(self, active: _Active, scene: Scene) -> None:
        command = active.command
        if command.cancel.is_set():
            self._finish(active, self._cancelled(command))
            return
        started = time.perf_counter()
        try:
            next(active.motion)
        except StopIteration as stop:
            self._active = None
            command.future.set_result(stop.value)
        except BaseException as error:
            self._active = None
            command.future.set_exception(error)
        finally:
            scene.busy_seconds += time.perf_counter() - started

    def _expire_parked(self) -> None:
        now = time.perf_counter()
        while self._parked and self._parked[0][1] <= now and self._active is not None:
            command, _ = self._parked.popleft()
            command.future.set_exception(self._busy(command, self._active))

    @staticmethod
    def _busy(command: _Command, active: _Active) -> WorldError:
        return WorldError(
            ErrorKind.FAILED_PRECONDITION,
            f"cannot {command.label}: the world is busy with {active.command.label};"
            " wait for it to finish or cancel it",
        )

    @staticmethod
    def _cancelled(command: _Command) -> WorldError:
        return WorldError(ErrorKind.CANCELLED, f"{command.label} was cancelled")

    def _finish(self, active: _Active, error: WorldError) -> None:
        self._active = None
        active.motion.close()
        if not active.command.future.done():
            active.command.future.set_exception(error)

    def _fail_all(self, error: WorldError) -> None:
        """End the running motion and refuse the parked ones ("{label}" in the message is
        replaced by each one's label)."""
        if self._active is not None:
            label = self._active.command.label
            self._finish(self._active, WorldError(error.kind, error.message.format(label=label)))
        while self._parked:
            command, _ = self._parked.popleft()
            message = error.message.format(label=command.label)
            command.future.set_exception(WorldError(error.kind, message))

    def _drain_after_stop(self) -> None:
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                return
            if isinstance(item, _Command) and item.future.set_running_or_notify_cancel():
                item.future.set_exception(WorldError(ErrorKind.UNAVAILABLE, "the world is closed"))

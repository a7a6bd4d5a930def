"""An operation's events one by one, read from WatchOperationBatches, else WatchOperation.

Why batches: the executive sends, in one NodeStateEventBatch, every event committed since
the stream's previous message, and watchers at the same place share that message. Under
load (a busy tree, many watchers, a slow client) that is far fewer, larger messages than
WatchOperation's one per event, for the same events in the same order, with the same end,
resumption (after_sequence) and errors. Every client path that follows events (the Python
client's wait/history, `btexec run`, `events`, `step`/`resume`/`restart`) reads them through
here, so callers keep iterating events and this is the one place that knows about batches.

Why a fallback: an older executive has no WatchOperationBatches and answers UNIMPLEMENTED;
one that checks tokens denies a method its role table does not name to any caller below
admin (PERMISSION_DENIED) before it could say UNIMPLEMENTED. Either answer, before
any event, sends the same request to WatchOperation instead, and the connection remembers
it (`Watching.batches`), so later watches on it go straight to WatchOperation: tried once
per connection. Were WatchOperation refused too, its own error is what the caller gets, as
before batches existed. Errors are gRPC's (grpc.RpcError), raised while iterating, exactly
as iterating the call itself raised them, so callers map them as they always did.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import TypeVar

import grpc
from btexec.v1 import executive_pb2, executive_pb2_grpc
from google.longrunning import operations_pb2

Started = TypeVar("Started")

# What the batch stream answers, before any event, when this caller cannot have it but may
# have WatchOperation (see the module's docstring).
PER_EVENT_ONLY = frozenset({grpc.StatusCode.UNIMPLEMENTED, grpc.StatusCode.PERMISSION_DENIED})


class Watching:
    """How one connection follows operations: batches until the executive refuses them."""

    def __init__(self, executive: executive_pb2_grpc.ExecutiveServiceStub) -> None:
        self.executive = executive
        # False once the executive refused WatchOperationBatches on this connection.
        self.batches = True

    def events(
        self,
        name: str,
        after_sequence: int = 0,
        timeout: float | None = None,
        *,
        with_operation: bool = False,
    ) -> EventStream:
        """The events of `name` after `after_sequence` (0: the current execution's whole
        history), until the execution ends; `timeout` (seconds) bounds the whole stream,
        a fallback included, as it bounded one WatchOperation call. With `with_operation`
        the executive may end the stream with the operation as it ended
        (EventStream.operation), which saves the caller a GetOperation."""
        return EventStream(self, name, after_sequence, timeout, with_operation)

    def around_start(self, name: str, start: Callable[[], Started]) -> tuple[EventStream, Started]:
        """Watch `name` from its start: the stream is in place (wait_subscribed) before
        `start()` (StartOperation) runs, so every event of the run arrives live rather than
        as a replay of what happened before the watch. Watching from sequence 0 loses
        nothing either way; this is about seeing it as it happens. On a failed start the
        stream is cancelled and the error raised."""
        stream = self.events(name)
        try:
            stream.wait_subscribed()
            return stream, start()
        except BaseException:
            stream.cancel()
            raise


class EventStream(Iterator[executive_pb2.NodeStateEvent]):
    """One watch: iterate it for NodeStateEvents (once); cancel() from any thread.

    The batch call starts at once (as a WatchOperation call did); a WatchOperation
    fallback starts when the refusal is read, on the first iteration."""

    def __init__(
        self,
        watching: Watching,
        name: str,
        after_sequence: int,
        timeout: float | None,
        with_operation: bool = False,
    ) -> None:
        self._watching = watching
        self._name = name
        self._after = after_sequence
        self._deadline = None if timeout is None else time.monotonic() + timeout
        self._lock = threading.Lock()
        self._cancelled = False
        self._batched = watching.batches
        self._call: grpc.Call | None = None  # the call now open, to cancel it
        # The operation as it ended, when the stream's last message held it (with_operation
        # asked for it; an executive older than that field, or WatchOperation, never sends it).
        self.operation: operations_pb2.Operation | None = None
        batches = None
        if self._batched:
            request = executive_pb2.WatchOperationBatchesRequest(
                name=name, after_sequence=after_sequence, with_operation=with_operation
            )
            batches = watching.executive.WatchOperationBatches(request, timeout=timeout)
            self._call = batches
        self._events = self._read(batches)

    @property
    def batched(self) -> bool:
        """True while the events come from WatchOperationBatches."""
        return self._batched

    def __next__(self) -> executive_pb2.NodeStateEvent:
        return next(self._events)

    def wait_subscribed(self) -> None:
        """Return once the executive has this stream in place (its headers arrived, sent
        before any event), so an operation started now is seen live from its first event.

        Only the batch stream promises that (the executive that offers it sends headers on
        subscribing); on a fallback this returns at once, and the WatchOperation call opens
        on the first read, after whatever the caller does next (an older executive sends
        its headers with its first event, which may not come before the start). A refused
        or failed call also returns here; iterating then falls back or raises its error."""
        call = self._call
        if self._batched and call is not None:
            call.initial_metadata()

    def cancel(self) -> None:
        """Stop the stream: iterating then raises CANCELLED (grpc), or ends if no call was
        open yet."""
        with self._lock:
            self._cancelled = True
            call = self._call
        if call is not None:
            call.cancel()

    def _read(
        self, batches: Iterator[executive_pb2.NodeStateEventBatch] | None
    ) -> Iterator[executive_pb2.NodeStateEvent]:
        if batches is not None:
            received = False
            try:
                for batch in batches:
                    received = True
                    if batch.HasField("operation"):  # the last message (with_operation)
                        self.operation = batch.operation
                    yield from batch.events
                return
            except grpc.RpcError as error:
                if received or error.code() not in PER_EVENT_ONLY:
                    raise
                self._watching.batches = False
        call = self._per_event_call()
        if call is not None:
            yield from call

    def _per_event_call(self) -> Iterator[executive_pb2.NodeStateEvent] | None:
        """The WatchOperation call with the same request and what is left of the timeout
        (None when the stream was cancelled first)."""
        remaining = None if self._deadline is None else max(self._deadline - time.monotonic(), 0)
        request = executive_pb2.WatchOperationRequest(name=self._name, after_sequence=self._after)
        with self._lock:
            if self._cancelled:
                return None
            self._batched = False
            call = self._watching.executive.WatchOperation(request, timeout=remaining)
            self._call = call
        return call

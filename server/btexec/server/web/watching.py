"""How the web view follows an operation: WatchOperationBatches, else WatchOperation.

Why batches: the executive sends, in one NodeStateEventBatch, every event committed since the
stream's previous message, and watchers at the same place share that message. With a page
open on a busy tree that is far fewer, larger messages than WatchOperation's one per event,
for the same events in the same order, with the same end, resumption (after_sequence) and
errors, so the executive spends less per watched operation. The page's SSE stream stays what
it was (one message per event, its id the sequence number): a batch is written to the browser
as its events' SSE messages in one piece. The operation page's stream and the per-node profile
both read events through here, so this is the one place in the web view that knows batches.

Why a fallback: an older executive has no WatchOperationBatches and answers UNIMPLEMENTED;
one that checks tokens denies a method its role table does not name to callers below admin
(PERMISSION_DENIED) before it could say UNIMPLEMENTED. Either answer, before any event, sends
the same request to WatchOperation instead, and the gateway's one connection remembers it
(`Watching.batches`), so later watches go straight to WatchOperation: tried once per
connection, as the Python client does (btexec.client.watching, which this package does not
import: that one is synchronous, the web view is grpc.aio). One difference, because the web
view's connection carries every browser's token: UNIMPLEMENTED is the executive's answer to
everyone and is remembered at once, while PERMISSION_DENIED is remembered only once the same
caller's WatchOperation answered, so a token allowed neither (its own error is what the page
gets, as before batches existed) does not turn batches off for the other sessions.
"""

from __future__ import annotations

from collections.abc import AsyncGenerator, AsyncIterator, Sequence

import grpc
from btexec.v1 import executive_pb2, executive_pb2_grpc

Metadata = Sequence[tuple[str, str]]
Events = Sequence[executive_pb2.NodeStateEvent]
Batches = grpc.aio.UnaryStreamCall[
    executive_pb2.WatchOperationBatchesRequest, executive_pb2.NodeStateEventBatch
]

# What the batch stream answers, before any event, when this caller cannot have it but may
# have WatchOperation (see the module's docstring).
PER_EVENT_ONLY = frozenset({grpc.StatusCode.UNIMPLEMENTED, grpc.StatusCode.PERMISSION_DENIED})


class Watching:
    """How the gateway's connection follows operations: batches until the executive refuses."""

    def __init__(self, executive: executive_pb2_grpc.ExecutiveServiceAsyncStub) -> None:
        self.executive = executive
        # False once the executive refused WatchOperationBatches on this connection.
        self.batches = True

    def watch(self, name: str, after_sequence: int = 0, metadata: Metadata = ()) -> Watch:
        """The events of `name` after `after_sequence` (0: the current execution's whole
        history), until the execution ends. The call starts now, as a WatchOperation call
        did; iterate the Watch for its events, a batch at a time, and close() it."""
        return Watch(self, name, after_sequence, metadata)


class Watch:
    """One watch of one operation: `async for events in watch` gives each message's events
    (consecutive, oldest first; one at a time after a fallback); gRPC's errors are raised
    while iterating, exactly as iterating the call itself raised them."""

    def __init__(
        self, watching: Watching, name: str, after_sequence: int, metadata: Metadata
    ) -> None:
        self._watching = watching
        self._name = name
        self._after = after_sequence
        self._metadata = metadata
        self._closed = False
        self._call: grpc.aio.Call | None = None  # the call now open, to cancel it
        batches = None
        if watching.batches:
            request = executive_pb2.WatchOperationBatchesRequest(
                name=name, after_sequence=after_sequence
            )
            batches = watching.executive.WatchOperationBatches(request, metadata=metadata)
            self._call = batches
        self._batched = batches is not None
        self._read = self._messages(batches)

    @property
    def batched(self) -> bool:
        """True while the events come from WatchOperationBatches."""
        return self._batched

    def __aiter__(self) -> AsyncIterator[Events]:
        return self._read

    async def close(self) -> None:
        """Cancel the call now open (the browser left, or the page has read enough)."""
        self._closed = True
        if self._call is not None:
            self._call.cancel()
        await self._read.aclose()

    async def _messages(
        self,
        batches: Batches | None,
    ) -> AsyncGenerator[Events]:
        refused: grpc.StatusCode | None = None
        if batches is not None:
            received = False
            try:
                async for batch in batches:
                    received = True
                    yield batch.events
                return
            except grpc.RpcError as error:
                if received or error.code() not in PER_EVENT_ONLY:
                    raise
                refused = error.code()
                if refused is grpc.StatusCode.UNIMPLEMENTED:
                    self._watching.batches = False
        if self._closed:
            return
        self._batched = False
        call = self._watching.executive.WatchOperation(
            executive_pb2.WatchOperationRequest(name=self._name, after_sequence=self._after),
            metadata=self._metadata,
        )
        self._call = call
        async for event in call:
            self._answered(refused)
            yield (event,)
        self._answered(refused)

    def _answered(self, refused: grpc.StatusCode | None) -> None:
        """WatchOperation answered this caller where the batch stream denied it: the
        executive's role table lacks the batch stream (remembered; see the docstring)."""
        if refused is grpc.StatusCode.PERMISSION_DENIED:
            self._watching.batches = False

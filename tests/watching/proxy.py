"""A gRPC server in front of a real executive: it forwards every call, bytes untouched, and
records which methods were called; methods it is told to refuse get gRPC's own UNIMPLEMENTED
("Method not found"), as from an executive that predates them.

It runs grpc.aio on a thread of its own (the client and the CLI under test are synchronous).
Headers are passed on when the executive sends them, so a client waiting for a watch's
headers waits for the executive's, through the proxy.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections.abc import AsyncIterator, Callable, Iterator

import grpc

Context = grpc.aio.ServicerContext[bytes, bytes]
Forward = Callable[[AsyncIterator[bytes], Context], AsyncIterator[bytes]]

BATCHES = "/btexec.v1.ExecutiveService/WatchOperationBatches"
PER_EVENT = "/btexec.v1.ExecutiveService/WatchOperation"


class RecordingProxy(grpc.GenericRpcHandler):
    """Forwards 127.0.0.1:<port> to `target`; `methods` lists each call's method, in order."""

    def __init__(self, target: str, refused: frozenset[str] = frozenset()) -> None:
        self._target = target
        self.refused = refused
        self.methods: list[str] = []
        self.address = ""
        self._channel: grpc.aio.Channel | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._serve, name="recording proxy", daemon=True)

    def watches(self) -> list[str]:
        """The watch methods called, in order (WatchOperationBatches or WatchOperation)."""
        return [m.rsplit("/", 1)[-1] for m in self.methods if m in (BATCHES, PER_EVENT)]

    def service(
        self, details: grpc.HandlerCallDetails
    ) -> grpc.RpcMethodHandler[bytes, bytes] | None:
        self.methods.append(details.method)
        if details.method in self.refused:
            return None  # gRPC answers UNIMPLEMENTED, as for a method the server lacks
        return grpc.stream_stream_rpc_method_handler(self._forwarding(details.method))

    def _forwarding(self, method: str) -> Forward:
        async def forward(requests: AsyncIterator[bytes], context: Context) -> AsyncIterator[bytes]:
            assert self._channel is not None
            metadata = tuple(
                (key, value)
                for key, value in context.invocation_metadata() or ()
                if key != "user-agent" and not key.startswith("grpc-")
            )
            call = self._channel.stream_stream(method)(
                requests, metadata=metadata, timeout=context.time_remaining()
            )
            try:
                await context.send_initial_metadata(await call.initial_metadata())
                async for response in call:
                    yield response
            except grpc.aio.AioRpcError as error:
                await context.abort(error.code(), error.details() or "")
            finally:
                call.cancel()

        return forward

    def _serve(self) -> None:
        asyncio.run(self._main())

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        self._channel = grpc.aio.insecure_channel(self._target)
        server = grpc.aio.server()
        server.add_generic_rpc_handlers((self,))
        port = server.add_insecure_port("127.0.0.1:0")
        await server.start()
        self.address = f"127.0.0.1:{port}"
        self._ready.set()
        try:
            await self._stop.wait()
        finally:
            await server.stop(None)
            await self._channel.close()

    def start(self) -> None:
        self._thread.start()
        if not self._ready.wait(30):
            raise RuntimeError("the recording proxy did not start")

    def close(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(30)


@contextlib.contextmanager
def recording_proxy(target: str, refused: frozenset[str] = frozenset()) -> Iterator[RecordingProxy]:
    proxy = RecordingProxy(target, refused)
    proxy.start()
    try:
        yield proxy
    finally:
        proxy.close()

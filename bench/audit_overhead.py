"""What the audit costs a mutating call, and what its writes cost the store's writer thread.

1. One in-process gRPC server answering CancelOperation at once (a stub handler, so only the
   interceptor's share is measured), with and without AuditInterceptor in front writing to a
   real SqliteStore through its StoreWriter; interleaved rounds, medians of per-call latency.
2. SqliteStore.append_audit: microseconds per entry in batches of 1 and of 100.

Prints `bench audit_overhead: ratio X (target 1.10)`, the ratio of the medians of (1).
"""

from __future__ import annotations

import asyncio
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import grpc
from btexec.server.security.audit import AuditInterceptor, AuditLog
from btexec.server.store.base import AuditRecord
from btexec.server.store.sqlite import SqliteStore
from btexec.server.store.writer import StoreWriter
from btexec.v1 import executive_pb2 as ex

METHOD = "/btexec.v1.ExecutiveService/CancelOperation"
CALLS = 400
ROUNDS = 5


async def _serve(interceptors: list[Any]) -> tuple[grpc.aio.Server, int]:
    async def cancel(request: bytes, context: grpc.aio.ServicerContext[Any, Any]) -> bytes:
        return b""

    handler = grpc.method_handlers_generic_handler(
        "btexec.v1.ExecutiveService",
        {"CancelOperation": grpc.unary_unary_rpc_method_handler(cancel)},
    )
    server = grpc.aio.server(interceptors=interceptors)
    server.add_generic_rpc_handlers((handler,))
    port = server.add_insecure_port("127.0.0.1:0")
    await server.start()
    return server, port


async def _latencies(port: int) -> list[float]:
    request = ex.CancelOperationRequest(name="operations/abc").SerializeToString()
    async with grpc.aio.insecure_channel(f"127.0.0.1:{port}") as channel:
        call = channel.unary_unary(METHOD)
        await call(request, timeout=5)  # warm the channel
        times = []
        for _ in range(CALLS):
            start = time.perf_counter()
            await call(request, timeout=5)
            times.append(time.perf_counter() - start)
    return times


async def calls(directory: Path) -> tuple[float, float]:
    store = SqliteStore(directory / "record.db")
    writer = StoreWriter(store)
    audit = AuditLog(writer)
    audited, audited_port = await _serve([AuditInterceptor(audit)])
    plain, plain_port = await _serve([])
    with_audit: list[float] = []
    without: list[float] = []
    try:
        for _ in range(ROUNDS):
            without += await _latencies(plain_port)
            with_audit += await _latencies(audited_port)
    finally:
        await audited.stop(None)
        await plain.stop(None)
        audit.flush_soon()
        await writer.close()
    kept = SqliteStore(directory / "record.db")
    count = len(kept.audit_entries(limit=1_000_000))
    kept.close()
    assert count == ROUNDS * (CALLS + 1), count
    return statistics.median(without), statistics.median(with_audit)


def store_writes(directory: Path) -> tuple[float, float]:
    store = SqliteStore(directory / "writes.db")
    entry = AuditRecord(0, time.time(), "alice", "operator", METHOD, "operations/abc", 0, "")
    start = time.perf_counter()
    for _ in range(500):
        store.append_audit([entry])
    single = (time.perf_counter() - start) / 500
    start = time.perf_counter()
    for _ in range(50):
        store.append_audit([entry] * 100)
    batched = (time.perf_counter() - start) / 5000
    store.close()
    return single * 1e6, batched * 1e6


def main() -> None:
    with tempfile.TemporaryDirectory() as folder:
        directory = Path(folder)
        without, with_audit = asyncio.run(calls(directory))
        single, batched = store_writes(directory)
    print(
        f"CancelOperation median latency: {without * 1e6:.0f} us plain, "
        f"{with_audit * 1e6:.0f} us audited"
    )
    print(
        f"append_audit: {single:.0f} us per entry alone, "
        f"{batched:.1f} us per entry in batches of 100"
    )
    print(f"bench audit_overhead: ratio {with_audit / without:.2f} (target 1.10)")


if __name__ == "__main__":
    main()

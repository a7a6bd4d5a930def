"""The loop-lag probe sees a held loop, and DiagnosticsService reports it from outside."""

from __future__ import annotations

import asyncio
import time

import grpc
from btexec.server.loop_lag import LoopLagMonitor
from btexec.v1 import diagnostics_pb2, diagnostics_pb2_grpc

from tests.support.loop_lag import loop_lag_max
from tests.support.processes import executive_argv, started


def _hold_loop(seconds: float) -> None:
    """Compute without yielding, as a costly request would: `seconds` of CPU time (on a busy
    machine that takes longer in wall-clock time)."""
    end = time.process_time() + seconds
    while time.process_time() < end:
        pass


async def _next_tick(monitor: LoopLagMonitor) -> None:
    """Wait for the probe's next measurement (the event this test waits on)."""
    monitor.last = -1.0
    while monitor.last == -1.0:
        await asyncio.sleep(0)


async def test_a_held_loop_shows_as_lag_and_reset_starts_a_new_window() -> None:
    monitor = LoopLagMonitor(interval=0.005)
    monitor.start()
    try:
        await _next_tick(monitor)
        _hold_loop(0.12)
        await _next_tick(monitor)
        assert monitor.max >= 0.1
        assert monitor.hold_max >= 0.1  # computation on the loop: the process used the CPU
        since = monitor.since
        monitor.reset()
        assert monitor.max == 0.0 and monitor.hold_max == 0.0 and monitor.since >= since
    finally:
        await monitor.stop()


async def test_diagnostics_service_reports_the_executive() -> None:
    with started(executive_argv(extra=["--no-world"])) as executive:
        async with grpc.aio.insecure_channel(executive.address) as channel:
            stub = diagnostics_pb2_grpc.DiagnosticsServiceStub(channel)
            first = await stub.GetDiagnostics(diagnostics_pb2.GetDiagnosticsRequest())
            assert first.rss_bytes > 10_000_000  # a Python process with grpc and protobuf
            assert first.operations_in_memory == 0 and first.live_operations == 0
            assert first.loop_lag_since.seconds > 0
            # An idle executive answers promptly: its lag is far below the 50 ms promise.
            lag = await loop_lag_max(channel, reset=True)
            assert 0.0 <= lag < 1.0
            second = await stub.GetDiagnostics(diagnostics_pb2.GetDiagnosticsRequest())
            assert second.loop_lag_since.ToNanoseconds() > first.loop_lag_since.ToNanoseconds()


def test_lag_without_cpu_use_is_not_a_hold() -> None:
    """A tick that was late while the process used no CPU (the machine was busy elsewhere)."""
    monitor = LoopLagMonitor()
    monitor.record(0.2, 0.001)
    assert (monitor.max, monitor.hold_max) == (0.2, 0.001)
    monitor.record(0.08, 0.5)  # two busy threads: CPU above the lag counts as the lag
    assert (monitor.max, monitor.hold_max) == (0.2, 0.08)

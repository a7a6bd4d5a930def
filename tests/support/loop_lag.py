"""Read an executive's loop-lag maximum (DiagnosticsService) from a test.

The promise "no request holds the loop for more than 50 ms" is checked from outside:
reset the window before the hostile part of a test, read the maximum after it. Assert on
the hold (what the executive caused); the lag also counts the machine's other load.
"""

from __future__ import annotations

from typing import NamedTuple

import grpc
from btexec.v1 import diagnostics_pb2, diagnostics_pb2_grpc

LOOP_LAG_LIMIT = 0.050
"""Seconds: DESIGN §10's bound on how long anything may hold the executive's loop."""


def _request(reset: bool) -> diagnostics_pb2.GetDiagnosticsRequest:
    return diagnostics_pb2.GetDiagnosticsRequest(reset_loop_lag_max=reset)


async def loop_lag_max(channel: grpc.aio.Channel, reset: bool = False) -> float:
    """The largest lag (seconds) since start or the last reset; `reset` starts a new window."""
    stub = diagnostics_pb2_grpc.DiagnosticsServiceStub(channel)
    answer = await stub.GetDiagnostics(_request(reset), timeout=10)
    return float(answer.loop_lag_max.ToNanoseconds()) / 1e9


async def loop_hold_max(channel: grpc.aio.Channel, reset: bool = False) -> float:
    """The largest hold (seconds): lag the executive caused itself, not the machine's load."""
    stub = diagnostics_pb2_grpc.DiagnosticsServiceStub(channel)
    answer = await stub.GetDiagnostics(_request(reset), timeout=10)
    return float(answer.loop_hold_max.ToNanoseconds()) / 1e9


def loop_hold_max_sync(address: str, reset: bool = False) -> float:
    """`loop_hold_max` over a blocking channel to `address`."""
    with grpc.insecure_channel(address) as channel:
        stub = diagnostics_pb2_grpc.DiagnosticsServiceStub(channel)
        answer = stub.GetDiagnostics(_request(reset), timeout=10)
    return float(answer.loop_hold_max.ToNanoseconds()) / 1e9


def loop_lag_max_sync(address: str, reset: bool = False) -> float:
    """`loop_lag_max` over a blocking channel to `address`."""
    with grpc.insecure_channel(address) as channel:
        stub = diagnostics_pb2_grpc.DiagnosticsServiceStub(channel)
        answer = stub.GetDiagnostics(_request(reset), timeout=10)
    return float(answer.loop_lag_max.ToNanoseconds()) / 1e9


class LoopFigures(NamedTuple):
    """Both maxima of one window, seconds: `hold` is what the 50 ms rule bounds."""

    lag: float
    hold: float

    def __str__(self) -> str:
        lag, hold = self.lag * 1000, self.hold * 1000
        return f"loop lag max {lag:.1f} ms (held by the executive {hold:.1f} ms)"


def loop_figures_sync(address: str, reset: bool = False) -> LoopFigures:
    """Lag and hold maxima since start or the last reset, in one call."""
    with grpc.insecure_channel(address) as channel:
        stub = diagnostics_pb2_grpc.DiagnosticsServiceStub(channel)
        answer = stub.GetDiagnostics(_request(reset), timeout=10)
    return LoopFigures(
        float(answer.loop_lag_max.ToNanoseconds()) / 1e9,
        float(answer.loop_hold_max.ToNanoseconds()) / 1e9,
    )

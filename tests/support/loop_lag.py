"""Read an executive's loop-lag maximum (DiagnosticsService) from a test.

The promise "no request holds the loop for more than 50 ms" is checked from outside:
reset the window before the hostile part of a test, read the maximum after it.
"""

from __future__ import annotations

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


def loop_lag_max_sync(address: str, reset: bool = False) -> float:
    """`loop_lag_max` over a blocking channel to `address`."""
    with grpc.insecure_channel(address) as channel:
        stub = diagnostics_pb2_grpc.DiagnosticsServiceStub(channel)
        answer = stub.GetDiagnostics(_request(reset), timeout=10)
    return float(answer.loop_lag_max.ToNanoseconds()) / 1e9

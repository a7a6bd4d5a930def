"""DiagnosticsService: the loop-lag probe's figures and what the executive holds.

Tests and operators need the lag from outside the process (the promise is about what a
client sees), and a count of operations, watchers and resident memory tells whether limits
and retention hold under load.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import grpc
from btexec.server.loop_lag import LoopLagMonitor
from btexec.server.operations import OperationManager
from btexec.server.services.errors import Context
from btexec.v1 import diagnostics_pb2, diagnostics_pb2_grpc

SERVICE_NAME = diagnostics_pb2.DESCRIPTOR.services_by_name["DiagnosticsService"].full_name
_PAGE = os.sysconf("SC_PAGE_SIZE")


def resident_bytes() -> int:
    """This process's resident set size (Linux /proc; 0 where there is none)."""
    try:
        with open("/proc/self/statm", encoding="ascii") as statm:
            return int(statm.read().split()[1]) * _PAGE
    except OSError:
        return 0


class DiagnosticsService(diagnostics_pb2_grpc.DiagnosticsServiceServicer):
    def __init__(
        self, manager: OperationManager, monitor: LoopLagMonitor, watchers: Callable[[], int]
    ) -> None:
        self._manager = manager
        self._monitor = monitor
        self._watchers = watchers

    async def GetDiagnostics(
        self, request: diagnostics_pb2.GetDiagnosticsRequest, context: Context
    ) -> diagnostics_pb2.Diagnostics:
        monitor = self._monitor
        answer = diagnostics_pb2.Diagnostics(
            operations_in_memory=self._manager.in_memory(),
            live_operations=len(self._manager.live()),
            watchers=self._watchers(),
            rss_bytes=resident_bytes(),
        )
        answer.loop_lag_max.FromNanoseconds(int(monitor.max * 1e9))
        answer.loop_lag_last.FromNanoseconds(int(monitor.last * 1e9))
        answer.loop_hold_max.FromNanoseconds(int(monitor.hold_max * 1e9))
        answer.loop_lag_since.FromNanoseconds(int(monitor.since * 1e9))
        if request.reset_loop_lag_max:
            monitor.reset()
        return answer


def add_diagnostics_service(
    server: grpc.aio.Server,
    manager: OperationManager,
    monitor: LoopLagMonitor,
    watchers: Callable[[], int],
) -> str:
    diagnostics_pb2_grpc.add_DiagnosticsServiceServicer_to_server(
        DiagnosticsService(manager, monitor, watchers), server
    )
    return SERVICE_NAME

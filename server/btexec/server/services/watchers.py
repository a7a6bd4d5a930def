"""How many WatchOperation streams are open, in total and per operation, within limits.

Each open stream holds a follower of an operation's event log and a gRPC call; a client
that opens them without end would pile up memory and work for every event. Past a limit
a new stream is refused with RESOURCE_EXHAUSTED naming the limit and its flag; streams
already open are untouched.
"""

from __future__ import annotations

from collections import Counter

from btexec.server.operations import ErrorKind, OperationError


class Watchers:
    """Counts open streams; `total` is what DiagnosticsService reports as `watchers`."""

    def __init__(self, max_total: int, max_per_operation: int) -> None:
        self.max_total = max_total
        self.max_per_operation = max_per_operation
        self.total = 0
        self._per_operation: Counter[str] = Counter()

    def acquire(self, operation_id: str) -> None:
        """One slot for a new stream; raises OperationError(EXHAUSTED) past a limit."""
        if self.total >= self.max_total:
            raise OperationError(
                ErrorKind.EXHAUSTED,
                f"{self.total} WatchOperation streams are open, the executive's limit "
                f"(--max-watchers {self.max_total}); close one or raise the limit",
            )
        if self._per_operation[operation_id] >= self.max_per_operation:
            raise OperationError(
                ErrorKind.EXHAUSTED,
                f"{self._per_operation[operation_id]} WatchOperation streams are open on "
                f"operation '{operation_id}', the executive's limit "
                f"(--max-watchers-per-operation {self.max_per_operation})",
            )
        self.total += 1
        self._per_operation[operation_id] += 1

    def of(self, operation_id: str) -> int:
        """Streams open on this operation."""
        return self._per_operation[operation_id]

    def release(self, operation_id: str) -> None:
        """The stream ended (finished, cancelled by its client or failed)."""
        self.total -= 1
        self._per_operation[operation_id] -= 1
        if not self._per_operation[operation_id]:
            del self._per_operation[operation_id]

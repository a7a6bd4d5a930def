"""How often a WatchOperationBatches stream sends while the executive is busy.

Each committed batch of an operation is one message on every stream watching it, and gRPC's
cost is per message: under the 30 x 10 load (bench/load.py; 30 operations, 10 streams each)
the loop spent 22% of its time in the sendmsg() calls of those messages (py-spy --native),
and the two client processes used as much CPU as the executive, on the same 2 cores. With
the record written by its own process, commits come sooner and carry fewer events, so there
were more, smaller messages (2.85 events each).

So a stream of an operation that several streams watch, while the loop runs late, waits
`PACE` after each message before it takes the next: whatever was committed meanwhile goes in
that one message. An operation watched by one stream, or an executive on time, sends each
batch at once, so a lone watcher's latency (and the end a client waits for) is unchanged.
"""

from __future__ import annotations

from btexec.server.loop_lag import LoopLagMonitor
from btexec.server.services.watchers import Watchers

PACE = 0.025
"""Seconds a paced stream leaves between its messages (events wait at most this long more)."""
LATE = 0.002
"""The loop counts as busy when its last probe woke at least this late (loop_lag.py)."""
SHARED = 2
"""Streams on one operation from which its streams are paced."""


class WatchPacing:
    """Whether, and how long, a stream waits before taking its next batch."""

    def __init__(self, lag: LoopLagMonitor, watchers: Watchers) -> None:
        self._lag, self._watchers = lag, watchers

    def delay(self, operation_id: str) -> float:
        """Seconds to wait after a message just sent on a stream of `operation_id`."""
        if self._lag.last < LATE or self._watchers.of(operation_id) < SHARED:
            return 0.0
        return PACE

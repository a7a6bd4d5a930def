"""The event seam's subscribers (events.EventSubscriber): a peer registered through the
interface sees every batch, in order, once, and only after the recorder committed it."""

from __future__ import annotations

from btexec.server.events import EventLog, EventRecord, EventSubscriber
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex


class HeldRecorder:
    """A recorder that commits only when told to (as a slow store does)."""

    def __init__(self) -> None:
        self.log: EventLog | None = None
        self.queued: list[list[EventRecord]] = []

    def on_events(self, batch: list[EventRecord]) -> None:
        self.queued.append(batch)

    def on_close(self) -> None:
        pass

    def commit_oldest(self) -> None:
        assert self.log is not None
        self.log.committed(self.queued.pop(0)[-1].sequence)


class Collector:
    """A subscriber that remembers what it was shown, and what the log had committed then."""

    def __init__(self, log: EventLog) -> None:
        self.log = log
        self.batches: list[list[int]] = []
        self.closes = 0

    def on_events(self, batch: list[EventRecord]) -> None:
        assert batch[-1].sequence <= self.log.committed_sequence  # committed before shown
        self.batches.append([record.sequence for record in batch])

    def on_close(self) -> None:
        self.closes += 1


def _emit(log: EventLog, count: int) -> None:
    for _ in range(count):
        log.emit(1, "t", 1, "n", bt.NODE_STATE_ACCEPTED, bt.NODE_STATE_RUNNING)
    log._flush()  # the loop's flush of this turn, run now


async def test_a_subscriber_sees_every_committed_batch_in_order_once() -> None:
    recorder = HeldRecorder()
    log = EventLog("operations/x", recorder)
    recorder.log = log
    log.reopen(1)
    collector = Collector(log)
    subscriber: EventSubscriber = collector  # through the declared interface
    log.subscribe(subscriber)

    _emit(log, 3)
    _emit(log, 2)
    assert collector.batches == []  # flushed to the recorder, not committed: nobody sees them
    recorder.commit_oldest()
    assert collector.batches == [[1, 2, 3]]
    _emit(log, 1)
    recorder.commit_oldest()
    recorder.commit_oldest()
    assert collector.batches == [[1, 2, 3], [4, 5], [6]]
    assert collector.closes == 0

    log.emit(1, "", 0, "", 0, 0, operation_state=ex.OPERATION_STATE_SUCCEEDED)
    log._flush()
    recorder.commit_oldest()
    assert collector.batches[-1] == [7] and collector.closes == 1  # the end, then on_close
    assert [s for batch in collector.batches for s in batch] == list(range(1, 8))


async def test_an_acknowledgement_covering_several_batches_shows_each_event_once() -> None:
    """A store that commits queued batches together acknowledges the last sequence only."""
    recorder = HeldRecorder()
    log = EventLog("operations/x", recorder)
    recorder.log = log
    collector = Collector(log)
    log.subscribe(collector)
    _emit(log, 2)
    _emit(log, 2)
    log.committed(4)
    log.committed(2)  # a late, smaller acknowledgement changes nothing
    assert collector.batches == [[1, 2, 3, 4]]


async def test_an_unsubscribed_peer_sees_nothing_more() -> None:
    recorder = HeldRecorder()
    log = EventLog("operations/x", recorder)
    recorder.log = log
    collector = Collector(log)
    log.subscribe(collector)
    _emit(log, 1)
    recorder.commit_oldest()
    log.unsubscribe(collector)
    _emit(log, 1)
    recorder.commit_oldest()
    log.close_for_good()
    assert collector.batches == [[1]] and collector.closes == 0

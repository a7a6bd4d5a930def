"""WatchOperationBatches messages stay under gRPC's default 4 MB: written values split them."""

from __future__ import annotations

from btexec.server.events import BATCH_VALUE_BYTES, EventRecord, message_sized


def write(sequence: int, size: int) -> EventRecord:
    return EventRecord(
        "operations/o", sequence, 1, "", 0, "", 0, 0, 0, "", 0, 0, "k", "t", b"x" * size
    )


def state(sequence: int) -> EventRecord:
    return EventRecord("operations/o", sequence, 1, "t", 1, "n", 0, 1, 0, "", 0)


def test_state_changes_go_in_one_part_uncopied() -> None:
    records = [state(i) for i in range(1, 1001)]
    parts = list(message_sized(records))
    assert len(parts) == 1 and parts[0] is records


def test_large_written_values_split_the_batch_in_order() -> None:
    big = BATCH_VALUE_BYTES * 6 // 10
    records = [state(1), write(2, big), state(3), write(4, big), write(5, 10), state(6)]
    parts = list(message_sized(records))
    assert [[r.sequence for r in part] for part in parts] == [[1, 2, 3], [4, 5, 6]]
    for part in parts:
        assert sum(len(r.value) for r in part if isinstance(r.value, bytes)) <= BATCH_VALUE_BYTES


def test_a_value_larger_than_the_bound_goes_alone() -> None:
    records = [write(1, 10), write(2, BATCH_VALUE_BYTES * 2), write(3, 10)]
    parts = list(message_sized(records))
    assert [[r.sequence for r in part] for part in parts] == [[1], [2], [3]]

"""The one duration check: every invalid google.protobuf.Duration is named, none converts."""

from __future__ import annotations

import pytest
from btexec.server import durations
from google.protobuf.duration_pb2 import Duration


@pytest.mark.parametrize(
    ("seconds", "nanos", "message"),
    [
        (9_000_000_000, 0, "9000000000 s exceeds the longest timeout, 30 days"),
        (2**63 - 1, 0, "is outside the Duration range"),
        (-(2**63), 0, "is outside the Duration range"),
        (315_576_000_001, 0, "is outside the Duration range"),
        (1, 1_000_000_000, "nanos 1000000000 is outside -999,999,999 to 999,999,999"),
        (0, -1_000_000_000, "nanos -1000000000 is outside"),
        (1, -1, "seconds 1 and nanos -1 have different signs"),
        (-1, 1, "seconds -1 and nanos 1 have different signs"),
        (-1, 0, "-1 s is negative; a timeout must be positive"),
        (0, -5, "-0.000000005 s is negative"),
        (0, 0, "must be positive, got 0 s"),
        (30 * 24 * 3600, 1, "2592000.000000001 s exceeds the longest timeout, 30 days"),
    ],
)
def test_an_invalid_timeout_names_its_field_and_problem(
    seconds: int, nanos: int, message: str
) -> None:
    with pytest.raises(durations.DurationError) as info:
        durations.timeout(
            Duration(seconds=seconds, nanos=nanos), "root.task.timeout", positive=True
        )
    assert str(info.value).startswith("root.task.timeout: ")
    assert message in str(info.value)


def test_valid_timeouts_convert_exactly() -> None:
    assert durations.timeout(Duration(seconds=30 * 24 * 3600), "t") == 30 * 24 * 3600
    assert durations.timeout(Duration(seconds=1, nanos=500_000_000), "t") == 1.5
    assert durations.timeout(Duration(), "t") == 0.0  # zero is a timeout unless positive=True
    assert durations.seconds(Duration(seconds=-2, nanos=-1), "d") == pytest.approx(-2.000000001)


def test_a_longest_of_its_own_is_named_in_seconds() -> None:
    with pytest.raises(durations.DurationError, match="61 s exceeds the longest timeout, 60 s"):
        durations.timeout(Duration(seconds=61), "t", longest=60)

"""Timestamps and durations to the nanosecond (celpy's hold microseconds): on the blackboard,
in expressions, in arithmetic and comparisons, and back into protobuf."""

from __future__ import annotations

from typing import Any

import pytest
from btexec.server.blackboard import Blackboard
from btexec.server.cel import CelEvaluationError, compile_expression
from btexec.server.cel_values import cel_to_any, message_to_cel, unpack_any
from google.protobuf import duration_pb2, timestamp_pb2

from tests.cel.messages import Sample


def board() -> Blackboard:
    bb = Blackboard(resolve=unpack_any)
    bb.set_message("a", timestamp_pb2.Timestamp(seconds=1_765_000_000, nanos=5))
    bb.set_message("b", timestamp_pb2.Timestamp(seconds=1_765_000_000, nanos=6))
    bb.set_message("d", duration_pb2.Duration(seconds=-1, nanos=-250))
    return bb


def run(text: str) -> Any:
    return compile_expression(text).evaluate(board())


@pytest.mark.parametrize(
    "text",
    [
        "a < b && a != b",
        "b - a == duration('1ns')",
        "a + duration('1ns') == b",
        "string(a) == '2025-12-06T05:46:40.000000005Z'",
        "string(d) == '-1.00000025s'",
        "type(a) == google.protobuf.Timestamp && type(d) == google.protobuf.Duration",
        "timestamp('2026-01-01T00:00:00.123456789Z') - timestamp('2026-01-01T00:00:00Z')"
        " == duration('123456789ns')",
        "timestamp(a) == a && duration(d) == d",
    ],
)
def test_nanoseconds_count(text: str) -> None:
    assert bool(run(text)), text


def test_nanoseconds_go_back_into_protobuf() -> None:
    packed = cel_to_any(run("a + duration('2ns')"))
    stamp = timestamp_pb2.Timestamp()
    assert packed.Unpack(stamp) and (stamp.seconds, stamp.nanos) == (1_765_000_000, 7)
    packed = cel_to_any(run("d"))
    span = duration_pb2.Duration()
    assert packed.Unpack(span) and (span.seconds, span.nanos) == (-1, -250)
    assert message_to_cel(span) == run("d")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("timestamp('9999-12-31T23:59:59.999999999Z') + duration('1ns')", "out of range"),
        ("timestamp('0001-01-01T00:00:00Z') - duration('1ns')", "out of range"),
        ("a + a", "no such overload"),
        ("d - a", "no such overload"),
    ],
)
def test_time_arithmetic_errors(text: str, message: str) -> None:
    with pytest.raises(CelEvaluationError, match=message):
        run(text)


def test_a_message_literal_keeps_nanoseconds() -> None:
    Sample()  # builds the test types into the default pool
    stamp = "timestamp('2026-01-01T00:00:00.000000001Z')"
    text = f"btexec.test.cel.v1.Sample{{stamp: {stamp}, took: duration('3ns')}}"
    assert bool(run(f"{text}.stamp == {stamp} && {text}.took == duration('3ns')"))
    assert not bool(run(f"{text}.stamp == timestamp('2026-01-01T00:00:00Z')"))

"""Durations from requests, checked before anything uses them: one rule for every field.

A google.protobuf.Duration is valid when its seconds are within +-315,576,000,000 (about
10,000 years) and its nanos within +-999,999,999 with the sign of the seconds. Anything else
is not a duration: converting it overflows (2**63-1 s raised OverflowError) or silently
means another value (out-of-range nanos). Timeouts have a btexec maximum as well, 30 days:
a longer one is a mistake, and far beyond it deadlines overflow (a 9e9 s Task timeout
timed out at once).
"""

from __future__ import annotations

from google.protobuf import duration_pb2

MAX_SECONDS = 315_576_000_000
MAX_NANOS = 999_999_999
LONGEST_TIMEOUT_SECONDS = 30 * 24 * 3600
LONGEST_TIMEOUT_TEXT = "30 days"


class DurationError(ValueError):
    """A duration that cannot be used; `str()` is "field: what is wrong"."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


def seconds(duration: duration_pb2.Duration, field: str) -> float:
    """The duration in seconds; DurationError when it is outside the Duration message's range."""
    whole, nanos = duration.seconds, duration.nanos
    if not -MAX_SECONDS <= whole <= MAX_SECONDS:
        raise DurationError(field, f"{whole} s is outside the Duration range (+-{MAX_SECONDS:,} s)")
    if not -MAX_NANOS <= nanos <= MAX_NANOS:
        raise DurationError(field, f"nanos {nanos} is outside -{MAX_NANOS:,} to {MAX_NANOS:,}")
    if (whole > 0 and nanos < 0) or (whole < 0 and nanos > 0):
        raise DurationError(
            field, f"seconds {whole} and nanos {nanos} have different signs (they must agree)"
        )
    return whole + nanos / 1e9


def timeout(
    duration: duration_pb2.Duration,
    field: str,
    *,
    positive: bool = False,
    longest: int = LONGEST_TIMEOUT_SECONDS,
) -> float:
    """A timeout in seconds: a valid duration, not negative (with `positive`, above zero),
    at most `longest` seconds (30 days unless given)."""
    value = seconds(duration, field)
    if value < 0:
        wanted = "positive" if positive else "0 s or more"
        raise DurationError(field, f"{_text(duration)} is negative; a timeout must be {wanted}")
    if positive and value == 0:
        raise DurationError(field, "must be positive, got 0 s")
    exact = duration.seconds + (1 if duration.nanos else 0)
    if exact > longest:
        limit = LONGEST_TIMEOUT_TEXT if longest == LONGEST_TIMEOUT_SECONDS else f"{longest} s"
        raise DurationError(field, f"{_text(duration)} exceeds the longest timeout, {limit}")
    return value


def _text(duration: duration_pb2.Duration) -> str:
    """9000000000 s, 1.5 s: the value as given, without float rounding."""
    if not duration.nanos:
        return f"{duration.seconds} s"
    sign = "-" if duration.seconds < 0 or duration.nanos < 0 else ""
    fraction = f"{abs(duration.nanos):09d}".rstrip("0")
    return f"{sign}{abs(duration.seconds)}.{fraction} s"

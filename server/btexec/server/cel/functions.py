"""CEL's operators and functions as btexec fixes them: comparisons, arithmetic, ``in``,
indexing, ``duration()``/``timestamp()``; and the grammar rules that name them."""

from __future__ import annotations

import datetime
import decimal
import math
import operator
import re
from collections.abc import Callable
from typing import Any

from btexec.server.cel.cost import TEXT_UNIT, charge, size
from btexec.server.cel_values import (
    EPOCH,
    MessageValue,
    OpaqueAny,
    cel_type_name,
    duration_from_nanos,
    format_duration,
    format_timestamp,
    is_integral,
    message_type_value,
    time_nanos,
    timestamp_from_nanos,
)
from celpy import celtypes
from celpy.evaluation import (
    CELEvalError,
    base_functions,
)

_MAX_TIME_TEXT = 64  # duration()/timestamp() string arguments


_TRUE = celtypes.BoolType(True)
_FALSE = celtypes.BoolType(False)
_BOOLS = (bool, celtypes.BoolType)


def _tn(value: Any) -> str:
    return cel_type_name(value)


_ORDER_KINDS = {
    "bool": "bool",
    "int": "number",
    "uint": "number",
    "double": "number",
    "string": "string",
    "bytes": "bytes",
    "google.protobuf.Timestamp": "timestamp",
    "google.protobuf.Duration": "duration",
}
"""The CEL types `<` orders (cel_type_name -> its ordering): numbers across int, uint and
double; each of the others only with itself."""


def _order_kind(value: Any) -> str | None:
    return _ORDER_KINDS.get(cel_type_name(value))


def _key_candidates(key: Any) -> tuple[Any, ...]:
    """The map keys equal to ``key`` under CEL's numeric equality (1 == 1u == 1.0)."""
    if isinstance(key, _BOOLS) or not isinstance(key, int | float):
        return (key,)
    if isinstance(key, float) and not is_integral(key):
        return ()
    number = int(key)
    found: list[Any] = []
    if -(2**63) <= number < 2**63:
        found.append(int.__new__(celtypes.IntType, number))
    if 0 <= number < 2**64:
        found.append(int.__new__(celtypes.UintType, number))
    if isinstance(key, celtypes.UintType):
        found.reverse()
    return tuple(found)


def _map_get(mapping: dict[Any, Any], key: Any) -> tuple[bool, Any]:
    for candidate in _key_candidates(key):
        try:
            if dict.__contains__(mapping, candidate):
                return True, mapping[candidate]
        except TypeError:  # celpy's int/uint keys refuse to compare with each other
            continue
    return False, None


def _map_equal(a: dict[Any, Any], b: dict[Any, Any]) -> bool:
    if len(a) != len(b):
        return False
    charge(len(a) + 1)
    for key, value in a.items():
        found, other = _map_get(b, key)
        if not found or not _equal(value, other):
            return False
    return True


def _equal(a: Any, b: Any) -> bool:
    """CEL equality: numbers by value across int/uint/double, other types must match."""
    if isinstance(a, _BOOLS) or isinstance(b, _BOOLS):
        return isinstance(a, _BOOLS) and isinstance(b, _BOOLS) and bool(a) == bool(b)
    if isinstance(a, int | float):
        if not isinstance(b, int | float):
            return False
        if isinstance(a, float) or isinstance(b, float):
            return float(a) == float(b)
        return int(a) == int(b)
    if isinstance(b, int | float):
        return False
    if isinstance(a, str):
        if not isinstance(b, str):
            return False
        charge(min(len(a), len(b)) // TEXT_UNIT + 1)
        return str(a) == str(b)
    if isinstance(a, bytes):
        if not isinstance(b, bytes):
            return False
        charge(min(len(a), len(b)) // TEXT_UNIT + 1)
        return bytes(a) == bytes(b)
    if a is None or b is None:
        return a is None and b is None
    if isinstance(a, list):
        if not isinstance(b, list) or len(a) != len(b):
            return False
        charge(len(a) + 1)
        return all(_equal(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, OpaqueAny) or isinstance(b, OpaqueAny):  # an Any of no type: its bytes
        return isinstance(a, OpaqueAny) and isinstance(b, OpaqueAny) and a.data == b.data
    if isinstance(a, MessageValue) or isinstance(b, MessageValue):
        return (
            isinstance(a, MessageValue)
            and isinstance(b, MessageValue)
            and a.type_name == b.type_name
            and _map_equal(a, b)
        )
    if isinstance(a, dict):
        return isinstance(b, dict) and _map_equal(a, b)
    if isinstance(a, datetime.datetime):
        return isinstance(b, datetime.datetime) and time_nanos(a) == time_nanos(b)
    if isinstance(a, datetime.timedelta):
        return isinstance(b, datetime.timedelta) and time_nanos(a) == time_nanos(b)
    if isinstance(a, type) or isinstance(b, type):
        return a is b
    try:
        return bool(a == b)
    except TypeError:
        return False


def _eq(a: Any, b: Any) -> Any:
    if isinstance(a, CELEvalError):
        return a
    if isinstance(b, CELEvalError):
        return b
    return _TRUE if _equal(a, b) else _FALSE


def _ne(a: Any, b: Any) -> Any:
    if isinstance(a, CELEvalError):
        return a
    if isinstance(b, CELEvalError):
        return b
    return _FALSE if _equal(a, b) else _TRUE


def _ordering(compare: Callable[[Any, Any], bool], symbol: str) -> Callable[[Any, Any], Any]:
    def ordered(a: Any, b: Any) -> Any:
        if isinstance(a, CELEvalError):
            return a
        if isinstance(b, CELEvalError):
            return b
        kind = _order_kind(a)
        if kind is None or kind != _order_kind(b):
            return CELEvalError(f"no such overload: {_tn(a)} {symbol} {_tn(b)}")
        if kind == "number":
            if isinstance(a, float) or isinstance(b, float):
                return _TRUE if compare(float(a), float(b)) else _FALSE  # as cel-spec: lossy
            return _TRUE if compare(int(a), int(b)) else _FALSE
        if kind in ("string", "bytes"):
            charge(min(size(a), size(b)))
        elif kind in ("timestamp", "duration"):  # to the nanosecond
            return _TRUE if compare(time_nanos(a), time_nanos(b)) else _FALSE
        return _TRUE if compare(a, b) else _FALSE

    return ordered


_NUMBER_KINDS = frozenset({"bool", "uint", "int", "double"})


def _num_kind(value: Any) -> str | None:
    kind = cel_type_name(value)
    return kind if kind in _NUMBER_KINDS else None


_MAX_DURATION_SECONDS = 315_576_000_000  # google.protobuf.Duration's range
_NUMERIC_ONLY = frozenset({"*", "/", "%"})


def _arithmetic(compute: Callable[[Any, Any], Any], symbol: str) -> Callable[[Any, Any], Any]:
    def arithmetic(a: Any, b: Any) -> Any:
        if isinstance(a, CELEvalError):
            return a
        if isinstance(b, CELEvalError):
            return b
        kind_a, kind_b = _num_kind(a), _num_kind(b)
        if "bool" in (kind_a, kind_b) or (
            kind_a is not None and kind_b is not None and kind_a != kind_b
        ):
            hint = (
                " (convert one side, e.g. with double() or int())"
                if "bool" not in (kind_a, kind_b)
                else ""
            )
            return CELEvalError(f"no such overload: {_tn(a)} {symbol} {_tn(b)}{hint}")
        if symbol == "+":
            if isinstance(a, list | str | bytes):
                charge(size(a) + size(b))  # before the copy is made: it may be huge
        elif symbol in _NUMERIC_ONLY and (kind_a is None or kind_b is None):
            # Python would repeat a string or list ('x' * n) or format a string ('%s' % x).
            return CELEvalError(f"no such overload: {_tn(a)} {symbol} {_tn(b)}")
        if isinstance(a, _TIMES) and isinstance(b, _TIMES):
            return _time_arithmetic(a, b, symbol)
        return compute(a, b)

    return arithmetic


def _divide(a: Any, b: Any) -> Any:
    """Division; doubles follow IEEE 754 (celpy 0.5.0 makes 0.0/0.0 infinity)."""
    if isinstance(a, float) and isinstance(b, float) and b == 0.0:
        if a == 0.0 or math.isnan(a):
            return celtypes.DoubleType(math.nan)
        return celtypes.DoubleType(math.copysign(math.inf, a) * math.copysign(1.0, b))
    return operator.truediv(a, b)


def _valid_key(key: Any) -> bool:
    return isinstance(key, int | str) or (isinstance(key, float) and is_integral(key))


def _in(item: Any, container: Any) -> Any:
    if isinstance(item, CELEvalError):
        return item
    if isinstance(container, CELEvalError):
        return container
    if isinstance(container, list):
        charge(len(container) + 1)
        return _TRUE if any(_equal(item, element) for element in container) else _FALSE
    if isinstance(container, dict) and not isinstance(container, MessageValue):
        if not _valid_key(item) and not isinstance(item, float):
            return CELEvalError(f"no such overload: {_tn(item)} in map")
        return _TRUE if _map_get(container, item)[0] else _FALSE
    return CELEvalError(f"no such overload: {_tn(item)} in {_tn(container)}")


def _short(value: Any) -> str:
    text = repr(str(value)) if isinstance(value, str) else str(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _index(container: Any, index: Any) -> Any:
    if isinstance(container, CELEvalError):
        return container
    if isinstance(index, CELEvalError):
        return index
    if isinstance(container, list):
        if (isinstance(index, int) and not isinstance(index, _BOOLS)) or (
            isinstance(index, float) and is_integral(index)
        ):
            position = int(index)
        elif isinstance(index, float):
            return CELEvalError(f"list index {index} is not a whole number")
        else:
            return CELEvalError(f"no such overload: list[{_tn(index)}]")
        if not 0 <= position < len(container):
            return CELEvalError(
                f"index {position} out of range for a list of size {len(container)}"
            )
        return list.__getitem__(container, position)
    if isinstance(container, MessageValue):
        return CELEvalError(
            f"no such overload: {container.type_name}[{_tn(index)}] (select fields with '.')"
        )
    if isinstance(container, dict):
        if not _valid_key(index):
            return CELEvalError(f"no such overload: map[{_tn(index)}]")
        found, value = _map_get(container, index)
        if found:
            return value
        return CELEvalError(f"no such key: {_short(index)}")
    return CELEvalError(f"no such overload: {_tn(container)}[{_tn(index)}]")


_DURATION = re.compile(r"([-+]?)((?:(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:ns|us|µs|ms|s|m|h))+)")
_DURATION_PART = re.compile(r"([0-9]+(?:\.[0-9]*)?|\.[0-9]+)(ns|us|µs|ms|s|m|h)")
_UNIT_NANOS = {
    "ns": 1,
    "us": 1_000,
    "µs": 1_000,
    "ms": 1_000_000,
    "s": 1_000_000_000,
    "m": 60_000_000_000,
    "h": 3_600_000_000_000,
}
_MAX_DURATION_NANOS = _MAX_DURATION_SECONDS * 1_000_000_000 + 999_999_999
_TIMES = (datetime.datetime, datetime.timedelta)


def _time_arithmetic(a: Any, b: Any, symbol: str) -> Any:
    """Timestamps and durations, added and subtracted to the nanosecond, range-checked."""
    where = f"{_tn(a)} {symbol} {_tn(b)}"
    stamp_a, stamp_b = isinstance(a, datetime.datetime), isinstance(b, datetime.datetime)
    left, right = time_nanos(a), time_nanos(b)
    total = left + right if symbol == "+" else left - right
    if symbol not in ("+", "-") or (stamp_a and stamp_b and symbol == "+"):
        return CELEvalError(f"no such overload: {where}")
    if stamp_b and not stamp_a:
        if symbol == "-":
            return CELEvalError(f"no such overload: {where}")
        a, b = b, a  # duration + timestamp
    if isinstance(a, datetime.datetime) and not (stamp_a and stamp_b):
        try:
            return timestamp_from_nanos(total, a.tzinfo)
        except (OverflowError, ValueError):
            return CELEvalError(f"timestamp out of range: {where}")
    if stamp_a and stamp_b and not -(2**63) <= total < 2**63:
        # as cel-go: a time difference is int64 nanoseconds
        return CELEvalError(f"duration out of range: {where}")
    if abs(total) > _MAX_DURATION_NANOS:
        return CELEvalError(f"duration out of range: {where}")
    return duration_from_nanos(total)


def _duration(value: Any) -> Any:
    """duration(): linear-time parsing (celpy 0.5.0's pattern is exponential on bad input)."""
    if isinstance(value, CELEvalError):
        return value
    if isinstance(value, datetime.timedelta):
        return value  # already one (a copy would lose nanoseconds)
    if not isinstance(value, str):
        return CELEvalError(f"no such overload: duration({_tn(value)})")
    text = str(value)
    if len(text) > _MAX_TIME_TEXT:
        return CELEvalError(f"invalid duration: {len(text)} characters (limit {_MAX_TIME_TEXT})")
    if text in ("0", "+0", "-0"):
        nanos = 0
    else:
        match = _DURATION.fullmatch(text)
        if match is None:
            return CELEvalError(f"invalid duration {_short(text)}")
        total = decimal.Decimal(0)
        for number, unit in _DURATION_PART.findall(match.group(2)):
            total += decimal.Decimal(number) * _UNIT_NANOS[unit]
        nanos = int(-total if match.group(1) == "-" else total)
    if abs(nanos) > _MAX_DURATION_NANOS:
        return CELEvalError(f"duration out of range: {_short(text)}")
    return duration_from_nanos(nanos)


_FRACTION = re.compile(r"(\.[0-9]{6})([0-9]{1,3})(?=[Zz+-])")


def _parse_timestamp(text: str) -> Any:
    """celpy parses RFC 3339 (to the microsecond); the digits past the sixth are added here."""
    extra = 0
    match = _FRACTION.search(text)
    if match is not None:
        extra = int(match.group(2).ljust(3, "0"))
        text = text[: match.start(2)] + text[match.end(2) :]
    value = celtypes.TimestampType(text)
    if not extra:
        return value
    try:
        return timestamp_from_nanos(time_nanos(value) + extra, value.tzinfo)
    except (OverflowError, ValueError):
        return CELEvalError(f"timestamp out of range: {_short(text)}")


def _timestamp(value: Any) -> Any:
    if isinstance(value, CELEvalError):
        return value
    if isinstance(value, str):
        if len(value) > _MAX_TIME_TEXT:
            limit = _MAX_TIME_TEXT
            return CELEvalError(f"invalid timestamp: {len(value)} characters (limit {limit})")
        return _parse_timestamp(str(value))
    if isinstance(value, datetime.datetime):
        return value  # already one (a copy would lose nanoseconds)
    if isinstance(value, int) and not isinstance(value, _BOOLS):
        try:
            moment = EPOCH + datetime.timedelta(seconds=int(value))
        except OverflowError:
            return CELEvalError(f"timestamp out of range: {int(value)} seconds")
        return celtypes.TimestampType(moment)
    return CELEvalError(f"no such overload: timestamp({_tn(value)})")


_FUNCTIONS: dict[str, Callable[..., Any]] = {
    "_==_": _eq,
    "_!=_": _ne,
    "_<_": _ordering(operator.lt, "<"),
    "_<=_": _ordering(operator.le, "<="),
    "_>_": _ordering(operator.gt, ">"),
    "_>=_": _ordering(operator.ge, ">="),
    "_+_": _arithmetic(operator.add, "+"),
    "_-_": _arithmetic(operator.sub, "-"),
    "_*_": _arithmetic(operator.mul, "*"),
    "_/_": _arithmetic(_divide, "/"),
    "_%_": _arithmetic(operator.mod, "%"),
    "_in_": _in,
    "_[_]": _index,
    "duration": _duration,
    "timestamp": _timestamp,
}


def _get_milliseconds(value: Any, *args: Any) -> Any:
    """celpy 0.5.0 returns a duration's total milliseconds; CEL wants the 0-999 part."""
    if isinstance(value, datetime.timedelta):
        total = (value.days * 86_400 + value.seconds) * 1000 + value.microseconds // 1000
        part = abs(total) % 1000
        return celtypes.IntType(-part if total < 0 else part)
    return base_functions["getMilliseconds"](value, *args)


_FUNCTIONS["getMilliseconds"] = _get_milliseconds


def int_of(value: Any) -> Any:
    """int(): a double outside int64 is a range error (celpy 0.5.0 lets -2**63 through)."""
    if isinstance(value, float) and not (-(2.0**63) < float(value) < 2.0**63):
        return CELEvalError(f"int() out of range: {float(value)}")
    return celtypes.IntType(value)


def type_of(value: Any) -> Any:
    """type(): a message's type is its message type value, not celpy's generic map type."""
    if isinstance(value, MessageValue):
        return message_type_value(value.descriptor)
    if isinstance(value, datetime.datetime):  # NanoTimestamp too
        return celtypes.TimestampType
    if isinstance(value, datetime.timedelta):
        return celtypes.DurationType
    return celtypes.TypeType(value)


_SYMBOLS = {
    "relation_lt": ("_<_", "<"),
    "relation_le": ("_<=_", "<="),
    "relation_gt": ("_>_", ">"),
    "relation_ge": ("_>=_", ">="),
    "relation_eq": ("_==_", "=="),
    "relation_ne": ("_!=_", "!="),
    "relation_in": ("_in_", "in"),
    "addition_add": ("_+_", "+"),
    "addition_sub": ("_-_", "-"),
    "multiplication_mul": ("_*_", "*"),
    "multiplication_div": ("_/_", "/"),
    "multiplication_mod": ("_%_", "%"),
    "unary_not": ("!_", "!"),
    "unary_neg": ("-_", "-"),
}


def string_of(value: Any) -> Any:
    """string(): timestamps in UTC with their fraction ('...05.5Z'), durations with theirs
    ('1.5s'); celpy 0.5.0 drops both fractions and keeps a timestamp's offset."""
    if isinstance(value, datetime.datetime):
        return celtypes.StringType(format_timestamp(value))
    if isinstance(value, datetime.timedelta):
        return celtypes.StringType(format_duration(value))
    return celtypes.StringType(value)


# Calls whose name is also a type value (``int``, ``type``): the name alone stays celpy's type
# class, a call goes to btexec's function.
CALLS: dict[str, Callable[[Any], Any]] = {"type": type_of, "int": int_of, "string": string_of}

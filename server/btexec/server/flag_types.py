"""The flags of btexec's server commands: their argparse types and environment defaults,
each defined once.

The limits (cli.py), the per-operation budgets (budget.py) and the retention counts all take
a whole number, written as people write large ones ("1_000_000", "1,000,000"); retention
ages and outage limits a duration ("90m", "12h"). Each type refuses what it does not read
with one message naming the text; argparse adds the flag. A flag whose default comes from a
BTEXEC_ environment variable names it in its help, in the same words for every command
(env_flag), so that `--help` tells how a deployment sets it.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


def whole_number(text: str) -> int:
    """'1,000' -> 1000; ArgumentTypeError for what is not a whole number."""
    try:
        return int(text.replace("_", "").replace(",", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a whole number") from None


_UNITS = {"s": 1.0, "m": 60.0, "h": 3600.0, "d": 86400.0}


def duration(text: str) -> float:
    """'3600', '90m', '12h', '30d' -> seconds, 0 or more (retention ages)."""
    number, scale = text.strip(), 1.0
    if number[-1:].lower() in _UNITS:
        number, scale = number[:-1], _UNITS[number[-1].lower()]
    try:
        value = float(number) * scale
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"'{text}' is not a duration (seconds, or a number with s, m, h or d)"
        ) from None
    if value < 0 or value != value or value == float("inf"):
        raise argparse.ArgumentTypeError(f"'{text}' is not a finite positive duration")
    return value


def refusing(
    parse: Callable[[str], T], bad: Callable[[T], bool], complaint: str
) -> Callable[[str], T]:
    """`parse`, then one ArgumentTypeError when `bad(value)`: `complaint` with {text} (what
    was given) and {value} (what it read) filled in. A flag type's range is one line."""

    def checked(text: str) -> T:
        value = parse(text)
        if bad(value):
            raise argparse.ArgumentTypeError(complaint.format(text=text, value=value))
        return value

    return checked


count = refusing(whole_number, lambda value: value < 0, "'{text}' is negative")
"""A whole number, 0 or more (0 is usually 'no limit' or 'keep all')."""

positive = refusing(whole_number, lambda value: value <= 0, "must be positive, got {value}")
"""A whole number above 0."""

positive_duration = refusing(duration, lambda value: value <= 0, "'{text}' is not a duration > 0")
"""A duration above 0 (how long an outage is borne)."""


def env_flag(
    parser: argparse.ArgumentParser,
    flag: str,
    env: str,
    default: str,
    help: str,  # argparse's own word
    *,
    shown: str | None = "%(default)s",
    **options: Any,
) -> None:
    """`flag`, defaulting to environment variable `env` when set, else `default`; its help
    ends "(env ENV; default SHOWN)", or "(env ENV)" when `shown` is None (no default worth
    saying). `options` go to add_argument as they are (type, metavar)."""
    said = f"env {env}" if shown is None else f"env {env}; default {shown}"
    parser.add_argument(
        flag, default=os.environ.get(env, default), help=f"{help} ({said})", **options
    )

"""The argparse types of `btexec serve`'s whole-number flags, defined once.

The limits (cli.py), the per-operation budgets (budget.py) and the retention counts all take
a whole number, written as people write large ones ("1_000_000", "1,000,000"), and refuse
anything else with one message naming the text; argparse adds the flag.
"""

from __future__ import annotations

import argparse


def whole_number(text: str) -> int:
    """'1,000' -> 1000; ArgumentTypeError for what is not a whole number."""
    try:
        return int(text.replace("_", "").replace(",", ""))
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a whole number") from None


def count(text: str) -> int:
    """A whole number, 0 or more (0 is usually 'no limit' or 'keep all')."""
    value = whole_number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"'{text}' is negative")
    return value


def positive(text: str) -> int:
    """A whole number above 0."""
    value = whole_number(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {value}")
    return value

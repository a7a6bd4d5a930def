"""How the listing commands (`ops`, `audit`, the server's `ops --db`) print their rows: one
JSON object a line with --json, a rich table on a terminal, and tab-separated columns under
an upper-case header otherwise, so that scripts can `cut` them and people can read them."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable, Mapping, Sequence

from rich.console import Console
from rich.table import Table

Row = Mapping[str, object]


def print_rows(
    rows: Sequence[Row],
    columns: Sequence[str],
    *,
    what: str,
    as_json: bool,
    wrapped: str,
    style: Callable[[Row], str] | None = None,
) -> None:
    """`rows` (every key with --json, else `columns`); the table is titled "N `what`", wraps
    only the `wrapped` column (the long free text) and styles each row by `style` (none: plain)."""
    if as_json:
        for row in rows:
            print(json.dumps(row))
    elif sys.stdout.isatty():
        table = Table(title=f"{len(rows)} {what}")
        for column in columns:
            table.add_column(column, no_wrap=column != wrapped)
        for row in rows:
            table.add_row(*(str(row[c]) for c in columns), style=style(row) if style else None)
        Console().print(table)
    else:
        print("\t".join(c.upper() for c in columns))
        for row in rows:
            print("\t".join(str(row[c]) for c in columns))

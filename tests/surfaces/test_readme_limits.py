"""The README's limits table says what `btexec serve` does: every flag it names exists, with
the default the table gives, and every limit flag of `serve` is in the table."""

from __future__ import annotations

import argparse
import re

from btexec.server.cli import build_parser

from tests.support.processes import REPO

UNITS = {"": 1, "KiB": 1024, "MiB": 1024**2, "GiB": 1024**3, "s": 1}
NONE = {"all", "forever"}  # the table's words for "no limit" (the flag's 0)


def _serve() -> argparse.ArgumentParser:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices["serve"]


def _rows() -> dict[str, str]:
    """flag -> the table's default cell."""
    text = (REPO / "README.md").read_text()
    table = text.split("## Limits", 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in table.splitlines():
        cells = [cell.strip() for cell in line.strip("|").split("|")]
        if len(cells) == 4 and cells[2].startswith("`--"):
            rows[cells[2].strip("`")] = cells[1]
    return rows


def _value(cell: str) -> float:
    """'1,000' -> 1000, '64 MiB' -> 67108864, '5 s' -> 5, 'forever' -> 0."""
    if cell in NONE:
        return 0
    match = re.match(r"([\d,.]+)\s*(KiB|MiB|GiB|s)?\b", cell)
    assert match, f"README limits table: no value in {cell!r}"
    return float(match.group(1).replace(",", "")) * UNITS[match.group(2) or ""]


def test_every_flag_in_the_table_has_the_default_it_says() -> None:
    actions = {option: action for action in _serve()._actions for option in action.option_strings}
    rows = _rows()
    assert len(rows) >= 15
    for flag, cell in rows.items():
        assert flag in actions, f"README names {flag}, which btexec serve does not have"
        default = actions[flag].default
        number = float(str(default).rstrip("s") or 0)
        assert _value(cell) == number, (
            f"{flag}: README says {cell!r}, serve's default is {default!r}"
        )


def test_every_limit_flag_of_serve_is_in_the_table() -> None:
    rows = _rows()
    limits = [
        option
        for action in _serve()._actions
        for option in action.option_strings
        if option.startswith(("--max-", "--keep-"))
    ]
    assert limits and [flag for flag in limits if flag not in rows] == []

"""Fenced blocks of a Markdown file, with where they start: what the doc tests check."""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

FENCE = re.compile(r"^```(\S*)\s*$")


@dataclass(frozen=True)
class Block:
    """One fenced block: its info string ("python", "console", ...), its text and the
    1-based line of its opening fence (for error messages that point into the doc)."""

    language: str
    text: str
    line: int

    @property
    def lines(self) -> list[str]:
        return self.text.splitlines()


def blocks(path: Path, language: str | None = None) -> list[Block]:
    """Every fenced block of the file (of one language when given), in order."""
    found: list[Block] = []
    opened: tuple[str, int] | None = None
    body: list[str] = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        match = FENCE.match(line)
        if opened is None:
            if match:
                opened, body = (match.group(1), number), []
        elif line.strip() == "```":
            found.append(Block(opened[0], "\n".join(body), opened[1]))
            opened = None
        else:
            body.append(line)
    if opened is not None:
        raise ValueError(f"{path}:{opened[1]}: a fenced block is never closed")
    return [b for b in found if language is None or b.language == language]


def is_excerpt(excerpt: list[str], whole: list[str]) -> bool:
    """Whether excerpt is a contiguous run of whole's lines."""
    size = len(excerpt)
    return any(whole[i : i + size] == excerpt for i in range(len(whole) - size + 1))


def missing_in_order(expected: list[str], actual: list[str]) -> str | None:
    """The first expected line not found in actual after the previous one ("..." lines
    stand for anything), or None when every line is there in order."""
    position = 0
    for line in expected:
        if line == "...":
            continue
        try:
            position = actual.index(line, position) + 1
        except ValueError:
            return line
    return None

"""Reads the commands and their expected outputs out of a Markdown walk-through.

The conventions are the ones docs/grpcurl.md states: in a ```console block a
command starts with "$ " and runs on while bash finds it incomplete (a
trailing backslash, an open quote) or to the end of a here-document; the lines
after it are its trimmed output, where "..." stands for lines left out and
"<...>" for a varying value; "[exit status N]" gives a non-zero exit status.
"""

from __future__ import annotations

import re
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

FENCE = re.compile(r"^```(\w*)\s*$")
HEREDOC = re.compile(r"<<-?\s*'?\"?(\w+)'?\"?")
EXIT = re.compile(r"^\[exit status (\d+)\]$")
PLACEHOLDER = re.compile(r"<[^<>]*>")
ASSIGNMENT = re.compile(r"^([A-Z_][A-Z0-9_]*)=\$\(")


@dataclass
class DocCommand:
    """One command of the document: its text, where it is, and what it should print."""

    text: str
    line: int
    expected: list[str] = field(default_factory=list)
    exit_status: int = 0

    @property
    def assigns(self) -> str | None:
        """The variable a `NAME=$(...)` command sets, else None."""
        match = ASSIGNMENT.match(self.text)
        return match.group(1) if match else None

    @property
    def trimmed(self) -> bool:
        return any(line.strip() == "..." for line in self.expected)


def _complete(text: str) -> bool:
    """True when bash can parse `text` as it stands (no open quote, paren or continuation)."""
    result = subprocess.run(["bash", "-n"], input=text + "\n", capture_output=True, text=True)
    return result.returncode == 0 and not text.rstrip().endswith("\\")


def extract(path: Path) -> list[DocCommand]:
    """Every command in the ```console blocks of `path`, with its expected output."""
    lines = path.read_text(encoding="utf-8").splitlines()
    commands: list[DocCommand] = []
    index = 0
    while index < len(lines):
        fence = FENCE.match(lines[index])
        index += 1
        if not fence or fence.group(1) != "console":
            continue
        current: DocCommand | None = None
        while index < len(lines) and not FENCE.match(lines[index]):
            line = lines[index]
            if line.startswith("$ "):
                start = index + 1
                text = line[2:]
                heredoc = HEREDOC.search(text)
                if heredoc:
                    while index + 1 < len(lines) and lines[index + 1] != heredoc.group(1):
                        index += 1
                        text += "\n" + lines[index]
                    index += 1
                    text += "\n" + lines[index]
                while not _complete(text):
                    index += 1
                    if index >= len(lines) or FENCE.match(lines[index]):
                        raise ValueError(f"{path}:{start}: the command never ends: {text!r}")
                    text += "\n" + lines[index]
                current = DocCommand(text, start)
                commands.append(current)
            elif current is None:
                raise ValueError(f"{path}:{index + 1}: output before any command: {line!r}")
            elif match := EXIT.match(line.strip()):
                current.exit_status = int(match.group(1))
            elif line.strip():
                current.expected.append(line.rstrip())
            index += 1
        index += 1
    return commands


def line_pattern(expected: str) -> re.Pattern[str]:
    """An expected line as a regex: literal text, each <...> matching any run of characters."""
    parts = PLACEHOLDER.split(expected)
    return re.compile(".*?".join(re.escape(part) for part in parts))


def mismatch(command: DocCommand, output: str) -> str | None:
    """None when `output` has the shape the document shows, else what differs.

    Expected lines must match output lines in order; without "..." they must
    be all the output lines.
    """
    actual = [line.rstrip() for line in output.splitlines() if line.strip()]
    wanted = [line for line in command.expected if line.strip() != "..."]
    if not command.trimmed and len(actual) != len(wanted):
        return f"expected {len(wanted)} lines, got {len(actual)}"
    position = 0
    for want in wanted:
        pattern = line_pattern(want)
        while position < len(actual) and not pattern.fullmatch(actual[position]):
            if not command.trimmed:
                return f"line {position + 1}: expected {want!r}, got {actual[position]!r}"
            position += 1
        if position == len(actual):
            return f"no output line (in order) matches {want!r}"
        position += 1
    return None

"""docs/skills.md, run: its excerpts are examples/tutorial/my_skills.py (the whole file, in
order), the server starts as the doc shows, and every other code block runs, in order, in
one namespace, against a real executive (with its world) and the real my_skills process."""

from __future__ import annotations

import re
import shlex
import sys
from collections.abc import Iterator

import pytest

from tests.docs.markdown import blocks, is_excerpt
from tests.support.processes import PYTHON, REPO, ServerProcess, executive_argv, started

DOC = REPO / "docs" / "skills.md"
SERVER = "examples/tutorial/my_skills.py"
MARK = f"# {SERVER}"
PYTHON_BLOCKS = blocks(DOC, "python")
EXCERPTS = [b for b in PYTHON_BLOCKS if b.lines[0] == MARK]
RUN = [b for b in PYTHON_BLOCKS if b.lines[0] != MARK]


def test_the_excerpts_are_the_whole_server_file_in_order() -> None:
    source = (REPO / SERVER).read_text().splitlines()
    shown: list[str] = []
    for block in EXCERPTS:
        assert is_excerpt(block.lines[1:], source), f"docs/skills.md:{block.line}: not {SERVER}"
        shown += block.lines[1:]
    body = [line for line in source if line.strip()]
    start = body.index("from __future__ import annotations")  # after the module docstring
    assert [line for line in shown if line.strip()] == body[start:]


@pytest.fixture(scope="module")
def my_skills() -> Iterator[ServerProcess]:
    (console,) = blocks(DOC, "console")
    command, *printed = console.lines
    argv = shlex.split(command.removeprefix("$ "))
    assert argv[:2] == [".venv/bin/python", SERVER]
    with started([PYTHON, str(REPO / SERVER), *argv[2:]]) as server:
        shown = [re.sub(r"127\.0\.0\.1:\d+", "127.0.0.1:<port>", line) for line in server.output]
        assert [line.rstrip("\n") for line in shown[: len(printed)]] == printed
        yield server


@pytest.fixture(scope="module")
def executive() -> Iterator[ServerProcess]:
    with started(executive_argv()) as server:
        yield server


def test_every_block_runs_in_order(my_skills: ServerProcess, executive: ServerProcess) -> None:
    assert len(RUN) >= 5
    sys.path.insert(0, str(REPO / "examples" / "tutorial"))
    try:
        namespace: dict[str, object] = {
            "EXECUTIVE": executive.address,
            "MY_SKILLS": my_skills.address,
            "__name__": "skills_doc",
        }
        for block in RUN:
            where = f"docs/skills.md:{block.line}"
            exec(compile(block.text, where, "exec"), namespace)  # the doc's own code
    finally:
        sys.path.remove(str(REPO / "examples" / "tutorial"))
        sys.modules.pop("my_skills", None)

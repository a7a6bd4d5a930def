"""docs/tutorial.md, run: every step file under examples/tutorial/ runs as the doc says (real
executive, real PyBullet world, real robot skill server, all on free ports and stopped by
the step itself), prints what the doc shows, and every code block is what the files hold."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from tests.docs.markdown import Block, blocks, is_excerpt, missing_in_order
from tests.support.processes import PYTHON, REPO

DOC = REPO / "docs" / "tutorial.md"
STEPS = REPO / "examples" / "tutorial"
PORT = re.compile(r"127\.0\.0\.1:\d+")
COMMAND = re.compile(r"^\$ \.venv/bin/python (examples/tutorial/\S+\.py)$")


def _runs() -> list[tuple[str, Block]]:
    """(step file, console block) for every console block of the doc."""
    found = []
    for block in blocks(DOC, "console"):
        match = COMMAND.match(block.lines[0])
        assert match, f"docs/tutorial.md:{block.line}: a console block must start with a step"
        found.append((match.group(1), block))
    return found


RUNS = _runs()


def test_every_step_file_is_run_by_the_doc() -> None:
    step_files = sorted(f"examples/tutorial/{p.name}" for p in STEPS.glob("step*.py"))
    assert step_files, "no step files"
    assert sorted(name for name, _ in RUNS) == step_files


def test_every_code_block_is_in_its_step_file() -> None:
    python = blocks(DOC, "python")
    assert len(python) >= len(RUNS)
    for block in python:
        where = f"docs/tutorial.md:{block.line}"
        first, *rest = block.lines
        assert first.startswith("# examples/tutorial/"), f"{where}: name the file first"
        source = (REPO / first[2:]).read_text().splitlines()
        assert rest and is_excerpt(rest, source), f"{where}: not what {first[2:]} holds"


@pytest.mark.timeout(600)
@pytest.mark.parametrize(("step", "block"), RUNS, ids=[Path(name).stem for name, _ in RUNS])
def test_step_prints_what_the_doc_shows(step: str, block: Block) -> None:
    result = subprocess.run(
        [PYTHON, step], cwd=REPO, capture_output=True, text=True, timeout=540, check=False
    )
    output = [PORT.sub("127.0.0.1:<port>", line) for line in result.stdout.splitlines()]
    where = f"docs/tutorial.md:{block.line} ({step})"
    assert result.returncode == 0, f"{where}: exit {result.returncode}\n{result.stderr}"
    missing = missing_in_order(block.lines[1:], output)
    assert missing is None, f"{where}: the doc shows {missing!r}; the step printed:\n" + "\n".join(
        output
    )


def test_a_failing_step_is_noticed() -> None:
    """The check above can fail: a doc line the step does not print is reported."""
    assert missing_in_order(["operation: SUCCEEDED"], ["operation: FAILED"]) is not None
    assert missing_in_order(["b", "a"], ["a", "b"]) == "a"
    assert not is_excerpt(["x = 1"], ["x = 2"])

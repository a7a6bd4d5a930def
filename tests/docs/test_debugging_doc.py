"""docs/debugging.md's code, run: the Python session is executed against a real executive
with the basic skill server (the doc's placeholder address replaced by the real one) and
ends as its comments say. The ```console blocks are run verbatim by
tests/debugging/test_debugging_doc.py; this test checks that they are all it runs, and that
every other block is run here or marked `<!-- output-only ... -->` (a transcript, checked by
the test the marker names), so a new block fails until something runs it."""

from __future__ import annotations

import re
from collections.abc import Iterator

import pytest
from btexec.client import Operation, connect
from btexec.client.solution import Solution
from btexec.v1 import behavior_tree_pb2 as bt_pb2

from tests.docs.markdown import blocks
from tests.support.processes import REPO, ServerProcess
from tests.surfaces.doc_commands import extract

DOC = REPO / "docs" / "debugging.md"
OPENING = re.compile(r"^\s*```")
OUTPUT_ONLY = "<!-- output-only"
(SESSION,) = blocks(DOC, "python")
PLACEHOLDER = '"127.0.0.1:50051"'


def test_every_block_is_run_or_marked_output_only() -> None:
    lines = DOC.read_text().splitlines()
    openings = [n for n, line in enumerate(lines, start=1) if OPENING.match(line)][::2]
    console = [b.line for b in blocks(DOC, "console")]
    commands = [c.line for c in extract(DOC)]
    for opening in console:  # each holds a command tests/debugging/test_debugging_doc.py runs
        closing = next(n for n in range(opening + 1, len(lines) + 1) if OPENING.match(lines[n - 1]))
        assert any(opening < line < closing for line in commands), (
            f"docs/debugging.md:{opening}: a console block without a `$ ` command"
        )
    covered = {SESSION.line, *console}
    unrun = [
        n for n in openings if n not in covered and not lines[n - 2].strip().startswith(OUTPUT_ONLY)
    ]
    assert not unrun, f"docs/debugging.md: blocks at lines {unrun} are neither run nor marked"
    assert len(openings) - len(covered) <= 1, "docs/debugging.md: keep output-only blocks few"


@pytest.fixture(scope="module")
def solution(basic_executive: ServerProcess) -> Iterator[Solution]:
    """A client of the package's executive (tests/docs/conftest.py)."""
    with connect(basic_executive.address) as solution:
        yield solution


def test_the_python_session_runs_as_its_comments_say(solution: Solution) -> None:
    assert PLACEHOLDER in SESSION.text, "docs/debugging.md: the session's address changed"
    code = SESSION.text.replace(PLACEHOLDER, repr(solution.address))
    namespace: dict[str, object] = {}
    exec(compile(code, f"docs/debugging.md:{SESSION.line}", "exec"), namespace)
    operation = namespace["operation"]
    assert isinstance(operation, Operation)
    assert operation.state.name == "SUCCEEDED"
    assert operation.metadata.execution == 2  # grip failed once: restarted
    states = {n.name: n.state for n in operation.metadata.behavior_tree.root.sequence.children}
    succeeded = bt_pb2.NODE_STATE_SUCCEEDED  # (the session closed its channel: no update())
    assert states == {"approach": succeeded, "grip": succeeded, "log": succeeded}, states

"""docs/nodes.md against the proto and a real executive: its reference blocks are the
proto's comments (generated, so they cannot drift), every node kind has a section, and every
example runs on a real executive with the basic skill server and ends as its comment says."""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator

import pytest
from btexec.client import BT, ExecutionFailed, connect
from btexec.client.solution import Solution
from btexec.v1 import behavior_tree_pb2 as bt_pb2

from tests.docs.markdown import Block, blocks
from tests.docs.nodes_doc import DOC, node_kinds, regenerate
from tests.docs.nodes_doc import blocks as proto_blocks
from tests.support.processes import ServerProcess

EXPECTED = re.compile(r"^# -> (SUCCEEDED|SUSPENDED|FAILED, ([A-Z_]+))$")
EXAMPLES = blocks(DOC, "python")


def test_the_reference_blocks_are_the_proto_comments() -> None:
    text = DOC.read_text()
    assert regenerate(text) == text, (
        "docs/nodes.md differs from behavior_tree.proto's comments: "
        "run `.venv/bin/python -m tests.docs.nodes_doc` and review the diff"
    )


def test_every_node_kind_has_a_section_and_an_example() -> None:
    text = DOC.read_text()
    documented = set(proto_blocks(text))
    for field, message in node_kinds().items():
        assert message.full_name in documented, f"docs/nodes.md has no block for Node.{field}"
    titles = re.findall(r"^## (\w+)$", text, re.MULTILINE)
    kinds = {message.name.removesuffix("Node") for message in node_kinds().values()}
    assert kinds <= set(titles), f"no section for {sorted(kinds - set(titles))}"
    assert len(EXAMPLES) >= len(kinds)


def test_every_example_says_how_it_ends() -> None:
    reasons = set(bt_pb2.FailureReason.keys())
    for block in EXAMPLES:
        match = EXPECTED.match(block.lines[-1])
        assert match, f"docs/nodes.md:{block.line}: the last line must be '# -> STATE[, REASON]'"
        if match.group(2):
            assert f"FAILURE_REASON_{match.group(2)}" in reasons, f"docs/nodes.md:{block.line}"


@pytest.fixture(scope="module")
def solution(basic_executive: ServerProcess) -> Iterator[Solution]:
    """A client of the package's executive (tests/docs/conftest.py)."""
    with connect(basic_executive.address) as solution:
        yield solution


@pytest.mark.parametrize("block", EXAMPLES, ids=[f"line{b.line}" for b in EXAMPLES])
def test_example_ends_as_its_comment_says(block: Block, solution: Solution) -> None:
    where = f"docs/nodes.md:{block.line}"
    namespace: dict[str, object] = {"BT": BT, "skills": solution.skills}
    exec(compile(block.text, where, "exec"), namespace)  # the doc's own code
    match = EXPECTED.match(block.lines[-1])
    assert match, where
    operation = solution.executive.run_async(namespace["tree"])
    with contextlib.suppress(ExecutionFailed):  # the state is checked below
        operation.wait(timeout=60)
    state = operation.state.name
    try:
        expected = match.group(1).split(",")[0]
        assert state == expected, f"{where}: ended {state}, the doc says {match.group(1)}"
        if match.group(2):
            root = operation.tree.root
            reason = bt_pb2.FailureReason.Name(root.failure_reason).removeprefix("FAILURE_REASON_")
            assert reason == match.group(2), f"{where}: root failed with {reason}"
    finally:
        if not operation.done:
            operation.cancel(timeout=30)

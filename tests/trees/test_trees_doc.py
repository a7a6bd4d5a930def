"""docs/trees.md, run: every Python block, in order, in one namespace, against a real
executive (with its PyBullet world) and the real robot skill server; then what the blocks
claim is checked from the namespace."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from tests.docs.markdown import blocks
from tests.support.processes import REPO, ServerProcess, executive_argv, skill_server_argv, started

DOC = REPO / "docs" / "trees.md"


@pytest.fixture(scope="module")
def cell() -> Iterator[ServerProcess]:
    with (
        started(skill_server_argv("robot.py")) as robot,
        started(executive_argv(robot.address)) as server,
    ):
        yield server


def test_every_python_block_runs_in_order(cell: ServerProcess) -> None:
    runnable = blocks(DOC, "python")
    assert len(runnable) == 3
    namespace: dict[str, Any] = {"EXECUTIVE": cell.address, "__name__": "trees_doc"}
    try:
        for block in runnable:
            exec(compile(block.text, f"docs/trees.md:{block.line}", "exec"), namespace)
        operation, red, green = namespace["operation"], namespace["red"], namespace["green"]
        assert operation.get_value(red.result.seen.object) == "red_cube"
        assert operation.get_value(green.result.seen.object) == "green_cube"
        seen_z = operation.get_value(green.result.seen.pose.z)
        assert abs(operation.get_value(green.result.gripper.z) - (seen_z + 0.2)) < 0.02
        scope = namespace["scope"]
        assert scope.endswith("-2-look_at")  # the Task is node 2 (the Sequence is 1)
        assert operation.blackboard.get_message(f"{scope}/params").object == "red_cube"
        assert operation.blackboard.get_message(f"{scope}/estimate").object == "red_cube"
    finally:
        solution = namespace.get("solution")
        if solution is not None:
            solution.executive.delete_tree("look_at")
            solution.close()

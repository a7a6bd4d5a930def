"""docs/recovery.md's code, run: the recovery pattern is built against a real executive with
the PyBullet world and the robot skill server, is the tree docs/recovery_pattern.json holds
(the file `btexec graph` draws in the doc), and runs; the error-code declaration raises what
the doc says; the for-each Loop walks three real estimates. The doc is read, not edited: the
placeholder address is replaced by the real one, the doc's undeclared names are supplied."""

from __future__ import annotations

import ast
import asyncio
import json
from collections.abc import Iterator

import pytest
from btexec.client import BT, connect
from btexec.client.solution import Solution
from btexec.client.tree import as_tree
from btexec.client.tree_files import load_tree
from btexec.examples.v1 import robot_pb2
from btexec.skills import SkillContext, SkillError
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from google.protobuf import json_format
from google.protobuf.descriptor_pool import DescriptorPool

from tests.docs.markdown import blocks
from tests.support.processes import REPO, executive_argv, skill_server_argv, started

DOC = REPO / "docs" / "recovery.md"
PATTERN, DECLARING, FOR_EACH = blocks(DOC, "python")[:3]
PLACEHOLDER = '"127.0.0.1:50051"'


@pytest.fixture(scope="module")
def solution() -> Iterator[Solution]:
    with (
        started(skill_server_argv("robot.py")) as robot,
        started(executive_argv(robot.address)) as executive,
    ):
        yield connect(executive.address)


def tree_files_json(node: bt_pb2.Node, pool: DescriptorPool) -> object:
    """A node as JSON data (proto field names), its skill parameters decoded."""
    text = json_format.MessageToJson(node, preserving_proto_field_name=True, descriptor_pool=pool)
    return json.loads(text)


GENERATED = {"return_value_name", "retry_counter_key", "loop_counter_key", "tree_id"}


def _without_generated_keys(value: object) -> object:
    """A tree as JSON data without the names the client generates (fresh on every build)."""
    if isinstance(value, dict):
        return {k: _without_generated_keys(v) for k, v in value.items() if k not in GENERATED}
    if isinstance(value, list):
        return [_without_generated_keys(v) for v in value]
    return value


def test_the_pattern_is_the_graphed_file_and_runs(solution: Solution) -> None:
    assert PLACEHOLDER in PATTERN.text, "docs/recovery.md: the pattern's address changed"
    code = PATTERN.text.replace(PLACEHOLDER, repr(solution.address))
    namespace: dict[str, object] = {}
    exec(compile(code, f"docs/recovery.md:{PATTERN.line}", "exec"), namespace)
    built = as_tree(namespace["tree"], "the pattern").proto()
    pool = solution.skills.descriptor_pool()
    shipped = load_tree(REPO / "docs" / "recovery_pattern.json", pool)
    assert _without_generated_keys(tree_files_json(built.root, pool)) == _without_generated_keys(
        tree_files_json(shipped.root, pool)
    ), "docs/recovery.md's pattern is not the tree docs/recovery_pattern.json holds"
    operation = solution.executive.run(namespace["tree"], timeout=120)
    assert operation.state.name == "SUCCEEDED"


def test_declaring_error_codes_raises_the_declared_code() -> None:
    namespace: dict[str, object] = {
        "GraspParams": robot_pb2.GraspParams,
        "GraspResult": robot_pb2.GraspResult,
    }
    exec(compile(DECLARING.text, f"docs/recovery.md:{DECLARING.line}", "exec"), namespace)
    grasp = namespace["grasp"]
    assert [e.code for e in grasp.errors] == [2101]  # type: ignore[attr-defined]
    with pytest.raises(SkillError) as raised:
        asyncio.run(grasp(robot_pb2.GraspParams(), SkillContext()))  # type: ignore[operator]
    assert raised.value.code == 2101


def test_the_for_each_loop_walks_three_estimates(solution: Solution) -> None:
    skills = solution.skills
    module = ast.parse(FOR_EACH.text)
    last = module.body[-1]
    assert isinstance(last, ast.Expr), "docs/recovery.md: the for-each block ends with the Loop"
    module.body[-1] = ast.Assign(targets=[ast.Name("loop", ast.Store())], value=last.value)
    ast.fix_missing_locations(module)
    namespace: dict[str, object] = {"BT": BT, "skills": skills, "robot_pb2": robot_pb2}
    exec(compile(module, f"docs/recovery.md:{FOR_EACH.line}", "exec"), namespace)
    looks = [
        BT.Task(skills.estimate_pose(object=cube, return_value_key=f"est_{cube}"))
        for cube in ("red_cube", "green_cube", "blue_cube")
    ]
    operation = solution.executive.run(BT.Sequence([*looks, namespace["loop"]]), timeout=180)
    moves = [
        e
        for e in operation.history()
        if e.node_name == "move_to_pose" and e.new_state == bt_pb2.NODE_STATE_SUCCEEDED
    ]
    assert operation.state.name == "SUCCEEDED" and len(moves) == 3

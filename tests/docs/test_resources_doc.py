"""docs/resources.md's code, run: the skill declaration is executed and declares what the
doc says; each `btexec serve` line starts a real executive (the file written as the doc
describes it) whose cell is what the doc says; every CreateOperation error the doc prints
is the real executive's message. A block the doc marks `<!-- output-only ... -->` is a
printed transcript (checked by the tests the marker names); every other block must be run
here, so a new block fails this test until it is."""

from __future__ import annotations

import json
import re
import shlex
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from btexec.examples.v1 import robot_pb2
from btexec.skills import Resource, SkillDefinition
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import executive_pb2, executive_pb2_grpc

from tests.docs.markdown import blocks
from tests.support.processes import (
    BTEXEC,
    REPO,
    ServerProcess,
    executive_argv,
    skill_server_argv,
    started,
)

DOC = REPO / "docs" / "resources.md"
OPENING = re.compile(r"^\s*```")
OUTPUT_ONLY = "<!-- output-only"
DECLARING, SERVING, ERRORS = blocks(DOC, "python")[0], blocks(DOC, "sh")[0], blocks(DOC, "")[0]


def test_every_block_is_run_or_marked_output_only() -> None:
    lines = DOC.read_text().splitlines()
    openings = [n for n, line in enumerate(lines, start=1) if OPENING.match(line)][::2]
    run_here = {DECLARING.line, SERVING.line, ERRORS.line}
    unrun = [
        n
        for n in openings
        if n not in run_here and not lines[n - 2].strip().startswith(OUTPUT_ONLY)
    ]
    assert not unrun, f"docs/resources.md: blocks at lines {unrun} are neither run nor marked"
    assert len(openings) - len(run_here) <= 1, "docs/resources.md: keep output-only blocks few"


def test_the_declaration_declares_the_slots() -> None:
    namespace: dict[str, object] = {
        "MoveJointsParams": robot_pb2.MoveJointsParams,
        "MoveResult": robot_pb2.MoveResult,
    }
    exec(compile(DECLARING.text, f"docs/resources.md:{DECLARING.line}", "exec"), namespace)
    move_joints = namespace["move_joints"]
    assert isinstance(move_joints, SkillDefinition)
    assert move_joints.resources == (Resource("arm", description="moves it"),)
    camera = namespace["CAMERA"]
    assert isinstance(camera, Resource) and camera.shared and camera.type == "camera"


@pytest.fixture(scope="module")
def robot() -> Iterator[ServerProcess]:
    with started(skill_server_argv("robot.py")) as server:
        yield server


def grab_tree(resources: dict[str, str], mode: int = 0) -> bt_pb2.BehaviorTree:
    """The doc's examples' tree: a Sequence whose child 0 is Task 'grab' (id 7)."""
    call = bt_pb2.BehaviorCall(
        skill_id="move_joints",
        resources=resources,
        conflict_handling_mode=mode,  # type: ignore[arg-type]
    )
    call.parameters.Pack(robot_pb2.MoveJointsParams(named_pose="home"))
    root = bt_pb2.Node(id=1, name="seq", sequence=bt_pb2.SequenceNode())
    root.sequence.children.add(id=7, name="grab", task=bt_pb2.TaskNode(call_behavior=call))
    return bt_pb2.BehaviorTree(tree_id="cell", root=root)


def refused(address: str, tree: bt_pb2.BehaviorTree) -> str:
    """CreateOperation's INVALID_ARGUMENT message for the tree."""
    with grpc.insecure_channel(address) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        with pytest.raises(grpc.RpcError) as error:
            stub.CreateOperation(
                executive_pb2.CreateOperationRequest(behavior_tree=tree), timeout=30
            )
    assert error.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    return str(error.value.details())


def serve_argv(line: str, robot: ServerProcess, cell_file: Path) -> list[str]:
    """The doc's line as run here: the real btexec, a free port, an in-memory record and the
    robot skill server added; the doc's cell.json is the file written from its description."""
    words = shlex.split(line)
    assert words[:2] == ["btexec", "serve"], line
    flags = [str(cell_file) if word == "cell.json" else word for word in words[2:]]
    argv = executive_argv(robot.address, extra=flags)
    assert argv[0] == BTEXEC
    return argv


def described_file() -> object:
    """The JSON the doc gives as the file's format (an inline `{"resources": ...}`)."""
    found = re.search(r"`(\{\"resources\": .*?\})`", DOC.read_text().replace("\n", " "))
    assert found, "docs/resources.md no longer shows the resource file's format"
    return json.loads(found.group(1))


def cell_of(address: str) -> str:
    """The cell's resources, as the executive lists them when a binding names none of them."""
    message = refused(address, grab_tree({"arm": "ur5"}))
    found = re.search(r"\(its resources: (.*?); btexec serve", message)
    assert found, message
    return found.group(1)


def test_each_serve_line_serves_the_described_cell(robot: ServerProcess, tmp_path: Path) -> None:
    cell_file = tmp_path / "cell.json"
    cell_file.write_text(json.dumps(described_file()))
    flag_line, file_line = SERVING.lines
    with started(serve_argv(flag_line, robot, cell_file)) as executive:
        assert cell_of(executive.address) == "panda (arm), panda_hand (gripper), camera (camera)"
    with started(serve_argv(file_line, robot, cell_file)) as executive:
        assert cell_of(executive.address) == "panda (arm)"


PATH = "root.sequence.children[0].task.call_behavior"
# The binding behind each line of the doc's error block, in order (the fourth needs a cell
# with two arms).
CASES: list[tuple[dict[str, str], int, bool]] = [
    ({"hand": "panda_hand"}, 0, False),
    ({"arm": "ur5"}, 0, False),
    ({"arm": "camera"}, 0, False),
    ({}, 0, True),
    ({}, 9, False),
]


def matches(doc_line: str, message: str) -> bool:
    """Whether the real message is the doc's line, a "..." in it standing for anything."""
    pattern = ".*".join(re.escape(part) for part in doc_line.split("..."))
    return re.fullmatch(pattern, message) is not None


def test_the_printed_errors_are_the_executives(robot: ServerProcess) -> None:
    assert len(ERRORS.lines) == len(CASES), "docs/resources.md: the error block changed"
    two_arms = ["--resource", "arm=left", "--resource", "arm=right"]
    with (
        started(executive_argv(robot.address)) as default_cell,
        started(executive_argv(robot.address, extra=two_arms)) as two_arm_cell,
    ):
        for doc_line, (resources, mode, needs_two_arms) in zip(ERRORS.lines, CASES, strict=True):
            address = (two_arm_cell if needs_two_arms else default_cell).address
            message = refused(address, grab_tree(resources, mode))
            assert message.startswith(PATH), message
            assert matches(doc_line, message), f"doc: {doc_line}\nreal: {message}"

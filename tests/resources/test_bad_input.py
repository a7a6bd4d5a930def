"""Bad equipment input: one clear error naming what is wrong and where, the rest runs on.

A Task binding a slot its skill does not declare, a resource the cell does not have, one of
the wrong type, an ambiguous default or an unknown conflict mode is INVALID_ARGUMENT at
CreateOperation naming the node and the slot; `btexec serve` refuses a malformed --resource
or --resource-file with one line; the client refuses an unknown slot before sending."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import grpc
import pytest
from btexec.client import BT, connect
from btexec.client.solution import Solution
from btexec.examples.v1 import robot_pb2
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import executive_pb2, executive_pb2_grpc

from tests.support.processes import ServerProcess, executive_argv, started


def grab_tree(
    resources: dict[str, str], mode: int = 0, skill: str = "move_joints"
) -> bt_pb2.BehaviorTree:
    call = bt_pb2.BehaviorCall(
        skill_id=skill,
        resources=resources,
        conflict_handling_mode=mode,  # type: ignore[arg-type]
    )
    if skill == "move_joints":
        call.parameters.Pack(robot_pb2.MoveJointsParams(named_pose="home"))
    root = bt_pb2.Node(id=1, name="seq", sequence=bt_pb2.SequenceNode())
    root.sequence.children.add(id=7, name="grab", task=bt_pb2.TaskNode(call_behavior=call))
    return bt_pb2.BehaviorTree(tree_id="cell", root=root)


def refused(address: str, tree: bt_pb2.BehaviorTree) -> str:
    with grpc.insecure_channel(address) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        with pytest.raises(grpc.RpcError) as error:
            stub.CreateOperation(
                executive_pb2.CreateOperationRequest(behavior_tree=tree), timeout=30
            )
    assert error.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    return str(error.value.details())


PATH = "root.sequence.children[0].task.call_behavior"


@pytest.mark.parametrize(
    ("resources", "mode", "where", "says"),
    [
        (
            {"hand": "panda_hand"},
            0,
            "resources['hand']",
            "Task 'grab' (id 7): skill 'move_joints' has no resource slot 'hand' (its slots: arm)",
        ),
        (
            {"arm": "ur5"},
            0,
            "resources['arm']",
            "slot 'arm' of skill 'move_joints' is bound to 'ur5', which the cell does not have "
            "(its resources: panda (arm), panda_hand (gripper), camera (camera);",
        ),
        (
            {"arm": "camera"},
            0,
            "resources['arm']",
            "needs a resource of type 'arm', and 'camera' is of type 'camera'",
        ),
        ({}, 9, "conflict_handling_mode", "Task 'grab' (id 7): unknown conflict handling mode 9"),
    ],
)
def test_a_bad_binding_is_invalid_argument_naming_the_node_and_slot(
    executive: ServerProcess, resources: dict[str, str], mode: int, where: str, says: str
) -> None:
    message = refused(executive.address, grab_tree(resources, mode))
    assert message.startswith(f"{PATH}.{where}: "), message
    assert says in message


def test_a_skill_without_slots_takes_no_binding(executive: ServerProcess) -> None:
    message = refused(executive.address, grab_tree({"arm": "panda"}, skill="dio_read_input"))
    assert "skill 'dio_read_input' has no resource slot 'arm' (its slots: none)" in message


def test_the_executive_runs_on_after_refusing(solution: Solution, executive: ServerProcess) -> None:
    refused(executive.address, grab_tree({"hand": "x"}))
    done = solution.executive.run(grab_tree({"arm": "panda"}), timeout=60)  # bound explicitly
    assert done.update().find_nodes("grab")[0].state == bt_pb2.NODE_STATE_SUCCEEDED


def test_the_client_refuses_an_unknown_slot_or_mode(solution: Solution) -> None:
    with pytest.raises(
        ValueError, match=r"move_joints has no resource slot 'hand' \(its slots: arm\)"
    ):
        solution.skills.move_joints(named_pose="home").with_resources(hand="panda_hand")
    with pytest.raises(ValueError, match="conflict_handling_mode is WAIT or FAIL, not 'LATER'"):
        solution.skills.move_joints().with_resources(conflict_handling_mode="LATER")


def serve_error(*flags: str) -> str:
    argv = [*executive_argv(), *flags]
    done = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done
    return done.stderr.strip()


def test_serve_refuses_a_malformed_resource(tmp_path: Path) -> None:
    assert serve_error("--resource", "panda") == (
        "btexec serve: --resource 'panda': expected TYPE=NAME, e.g. arm=panda"
    )
    assert "resource 'left' is described twice" in serve_error(
        "--resource", "arm=left", "--resource", "gripper=left"
    )
    bad = tmp_path / "cell.json"
    bad.write_text(json.dumps({"resources": [{"name": "panda"}]}))
    assert serve_error("--resource-file", str(bad)) == (
        f"btexec serve: --resource-file {bad}: resources[0].type: missing or not a string"
    )
    assert "No such file or directory" in serve_error("--resource-file", str(tmp_path / "no.json"))


def test_a_described_cell_replaces_the_default(robot: ServerProcess, tmp_path: Path) -> None:
    """Two arms (flags) and a file: a Task must say which arm; bound, it runs."""
    cell = tmp_path / "cell.json"
    cell.write_text(
        json.dumps(
            {"resources": [{"name": "hand", "type": "gripper"}, {"name": "cam", "type": "camera"}]}
        )
    )
    flags = ["--resource", "arm=left", "--resource", "arm=right", "--resource-file", str(cell)]
    with started(executive_argv(robot.address, extra=flags)) as cell_executive:
        message = refused(cell_executive.address, grab_tree({}))
        assert message.startswith(f"{PATH}.resources['arm']: ")
        assert (
            "needs a resource of type 'arm' and the cell has several: left, right; bind one"
            in message
        )
        solution = connect(cell_executive.address)
        done = solution.executive.run(grab_tree({"arm": "left"}), timeout=60)
        assert done.update().find_nodes("grab")[0].state == bt_pb2.NODE_STATE_SUCCEEDED
        look = BT.Task(solution.skills.estimate_pose(object="red_cube"), name="look")
        solution.executive.run(look, timeout=60)  # camera: the file's 'cam', the only one

"""examples/trees/pick.json, registered and called three times by examples/trees/pick_cell.json
against the real PyBullet cell (the robot skill server, the executive's world): each cube
ends in the tray, each call had its own scope and returns its own result. Also the same from
the client, with typed parameters (a btexec.v1.Pose message for `place`), and `btexec trees`.
"""

from __future__ import annotations

import json
import subprocess
from collections.abc import Iterator
from typing import Any

import grpc
import pytest
from btexec.client import BT, connect
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import world_pb2, world_pb2_grpc

from tests.support.cli import run_cli
from tests.support.processes import (
    BTEXEC,
    REPO,
    ServerProcess,
    executive_argv,
    skill_server_argv,
    started,
)

SEED = 0
PICK = REPO / "examples" / "trees" / "pick.json"
CELL = REPO / "examples" / "trees" / "pick_cell.json"
CUBES = ("red_cube", "green_cube", "blue_cube")
RESULT_KEYS = ("red", "green", "blue")


@pytest.fixture(scope="module")
def robot() -> Iterator[ServerProcess]:
    with started(skill_server_argv("robot.py")) as server:
        yield server


@pytest.fixture(scope="module")
def cell(robot: ServerProcess) -> Iterator[ServerProcess]:
    with started(executive_argv(robot.address, extra=["--seed", str(SEED)])) as server:
        yield server


@pytest.fixture
def world(cell: ServerProcess) -> Iterator[world_pb2_grpc.WorldServiceStub]:
    with grpc.insecure_channel(cell.address) as channel:
        stub = world_pb2_grpc.WorldServiceStub(channel)
        stub.Reset(world_pb2.ResetRequest(seed=SEED), timeout=30)
        yield stub


def btexec(address: str, *args: str) -> subprocess.CompletedProcess[str]:
    """`btexec ARGS --address ADDRESS` in this process (tests/support/cli.py)."""
    return run_cli([*args, "--address", address])


def btexec_process(address: str, *args: str) -> subprocess.CompletedProcess[str]:
    """The installed `btexec ARGS --address ADDRESS` as a subprocess."""
    return subprocess.run(
        [BTEXEC, *args, "--address", address], capture_output=True, text=True, timeout=120
    )


@pytest.fixture
def registered(cell: ServerProcess) -> Iterator[str]:
    """pick.json registered through the CLI; deleted afterwards."""
    done = btexec(cell.address, "trees", "register", str(PICK))
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("registered pick(object: string, place: btexec.v1.Pose) -> ")
    yield cell.address
    deleted = btexec(cell.address, "trees", "delete", "pick")
    assert deleted.returncode == 0 and deleted.stdout == "deleted tree pick\n", deleted


def in_tray(world: world_pb2_grpc.WorldServiceStub) -> dict[str, bool]:
    listed = world.ListObjects(world_pb2.ListObjectsRequest(), timeout=30)
    return {o.name: o.in_tray for o in listed.objects}


def test_the_cell_tree_picks_three_cubes_with_one_pick_tree(
    registered: str, world: world_pb2_grpc.WorldServiceStub
) -> None:
    assert not any(in_tray(world).values())
    with connect(registered) as solution:
        operation = solution.executive.run(BT.load(CELL, solution.skills), timeout=300)
        results: list[Any] = [operation.blackboard.get_message(key) for key in RESULT_KEYS]
        assert [r.object for r in results] == list(CUBES)  # each call's own result
        assert all(r.in_tray for r in results)
        assert [r.estimate.object for r in results] == list(CUBES)
        # Three scopes, one per call (the cell tree's id is "root"; Tasks 3, 4 and 5).
        params: list[Any] = [
            operation.blackboard.get_message(f"root-{n}-pick/params") for n in (3, 4, 5)
        ]
        assert [p.object for p in params] == list(CUBES)
        assert len({(p.place.x, p.place.y) for p in params}) == 3
        seen: list[Any] = [
            operation.blackboard.get_message(f"root-{n}-pick/estimate") for n in (3, 4, 5)
        ]
        assert [s.object for s in seen] == list(CUBES)
        # The called copies are in the operation's tree: each call's nodes have their states.
        tree = operation.update().tree
        calls = [c for c in tree.root.sequence.children if c.task.HasField("called_tree")]
        assert [c.task.called_tree.tree_id for c in calls] == [f"root-{n}-pick" for n in (3, 4, 5)]
        assert all(c.task.called_tree.root.state == bt_pb2.NODE_STATE_SUCCEEDED for c in calls)
        grasps = operation.find_nodes("grasp")  # the client walks into the called copies
        assert [g.state for g in grasps] == [bt_pb2.NODE_STATE_SUCCEEDED] * 3
    assert in_tray(world) == dict.fromkeys(CUBES, True)


def test_btexec_run_reads_the_cell_file_with_the_tree_parameters_type(
    registered: str, world: world_pb2_grpc.WorldServiceStub
) -> None:
    """pick_cell.json's static parameters are btexec.trees.pick.Parameters: `btexec run`
    gets that type from the registry, as it gets a skill's (the real executable)."""
    done = btexec_process(registered, "run", str(CELL))
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr
    assert "SUCCEEDED" in done.stdout.splitlines()[-1]
    assert in_tray(world) == dict.fromkeys(CUBES, True)


def test_the_client_calls_pick_with_typed_parameters(
    registered: str, world: world_pb2_grpc.WorldServiceStub
) -> None:
    tray = world.ListObjects(world_pb2.ListObjectsRequest(), timeout=30).tray
    with connect(registered) as solution:
        pick = solution.skills.pick
        assert pick.parameter_names() == ["object", "place"]
        slots = [(-0.06, -0.05), (0.06, -0.05), (0.0, 0.06)]
        calls = [
            pick(
                object=cube,
                place=world_pb2.Pose(x=tray.pose.x + dx, y=tray.pose.y + dy, z=tray.pose.z + 0.03),
                return_value_key=f"picked_{cube}",
            )
            for cube, (dx, dy) in zip(CUBES, slots, strict=True)
        ]
        tree = BT.Sequence([BT.Task(c, name=f"pick {c.parameters.object}") for c in calls])
        operation = solution.executive.run(tree, timeout=300)
        for cube, call in zip(CUBES, calls, strict=True):
            assert operation.get_value(call.result.object) == cube
            assert operation.get_value(call.result.in_tray) is True
    assert in_tray(world) == dict.fromkeys(CUBES, True)


def test_btexec_trees_lists_and_shows_the_registered_tree(registered: str) -> None:
    listed = btexec(registered, "trees")
    assert listed.returncode == 0, listed.stderr
    assert listed.stdout.startswith("pick(object: string, place: btexec.v1.Pose) -> (object: ")
    row = json.loads(btexec(registered, "trees", "list", "--json").stdout)
    assert row["id"] == "pick" and row["parameter_type"] == "btexec.trees.pick.Parameters"
    assert [f["name"] for f in row["results"]] == ["object", "estimate", "placed", "in_tray"]
    shown = btexec(registered, "trees", "show", "pick")
    assert shown.returncode == 0, shown.stderr
    assert "result = {'object': grasped.object" in shown.stdout
    assert '"skillId": "estimate_pose"' in shown.stdout
    missing = btexec(registered, "trees", "show", "nope")
    assert missing.returncode != 0
    assert "tree 'nope' not found (registered: pick)" in missing.stderr
    usage = btexec(registered, "trees", "delete")
    assert usage.returncode != 0 and "trees delete needs ID" in usage.stderr

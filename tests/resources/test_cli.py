"""The CLI shows equipment: `btexec skills` lists each skill's resource slots, and the event
view (`btexec events`) names what a WAITING Task waits for and who holds it."""

from __future__ import annotations

import json
import subprocess

from btexec.client import BT
from btexec.client.solution import Solution

from tests.resources.conftest import S, drill, node_is, watch_until
from tests.support.cli import run_cli
from tests.support.processes import BTEXEC, ServerProcess


def btexec(*argv: str, process: bool = False) -> str:
    """`btexec ARGV`'s output: in this process (tests/support/cli.py), or with `process` the
    installed executable as a subprocess."""
    if process:
        done = subprocess.run([BTEXEC, *argv], capture_output=True, text=True, timeout=60)
    else:
        done = run_cli(argv)
    assert done.returncode == 0, done
    return done.stdout


def test_skills_shows_the_resource_slots(executive: ServerProcess) -> None:
    plain = btexec("skills", "grasp", "--address", executive.address)
    assert "  resource arm: arm moves it" in plain
    assert "  resource gripper: gripper opens or closes it" in plain
    rows = [
        json.loads(line)
        for line in btexec("skills", "--json", "--address", executive.address).splitlines()
    ]
    by_id = {row["id"]: row for row in rows}
    assert by_id["estimate_pose"]["resources"] == [
        {
            "slot": "camera",
            "type": "camera",
            "shared": True,
            "description": "looks through it (read-only)",
        }
    ]
    assert [r["slot"] for r in by_id["move_joints"]["resources"]] == ["arm"]
    assert "resources" not in by_id["dio_read_input"]


def test_events_show_the_waiting_task_and_its_holder(
    solution: Solution, executive: ServerProcess
) -> None:
    skills = solution.skills
    drill(solution, "stall", "move_joints")
    holding = solution.executive.run_async(
        BT.Task(skills.move_joints(named_pose="survey"), name="holder")
    )
    watch_until(executive.address, holding, node_is("holder", S.NODE_STATE_RUNNING))
    waiting = solution.executive.run_async(
        BT.Task(skills.move_joints(named_pose="home"), name="waiter")
    )
    watch_until(executive.address, waiting, node_is("waiter", S.NODE_STATE_WAITING))
    shown = btexec("events", waiting.name, "--address", executive.address, process=True)
    lines = shown.splitlines()
    (line,) = [text for text in lines if "-> WAITING" in text]
    assert "'waiter' RUNNING -> WAITING (waiting for arm 'panda' (slot arm) held by " in line
    assert f"{holding.name} tree '{holding.tree.tree_id}' node 1 'holder')" in line
    drill(solution, "unstall", "move_joints")
    holding.wait(60)
    waiting.wait(60)


def test_the_client_skill_help_shows_the_slots(solution: Solution) -> None:
    help_text = solution.skills.estimate_pose.__doc__ or ""
    assert "Resources (slot: type; held for the whole call):" in help_text
    assert "    camera: camera (shared) - looks through it (read-only)" in help_text

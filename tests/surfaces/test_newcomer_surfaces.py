"""Surfaces a newcomer trips on (issue 14), against real processes: the unreachable-executive
error first and saying the way out, `btexec skills register ADDRESS`, a missing blackboard
key listing the keys there are, and `ops` naming trees built in Python."""

from __future__ import annotations

import inspect
import json
from collections.abc import Iterator

import pytest
from btexec.client import BT, connect

from tests.support.processes import (
    ServerProcess,
    executive_argv,
    skill_server_argv,
    started,
)

from .cli_support import TREES, btexec, free_port_address, sleep_tree, start

WAY_OUT = (
    "start one with `btexec serve`, or point to yours with --address HOST:PORT or BTEXEC_ADDRESS ("
)
CLIENT_COMMANDS = [
    ["run", str(TREES / "greet.json")],
    ["ops"],
    ["events", "abc"],
    ["blackboard", "abc", "key"],
    ["cancel", "abc"],
    ["graph", "abc"],
    ["health"],
    ["skills"],
    ["skills", "register", "127.0.0.1:1"],
    ["break", "abc", "1"],
    ["step", "abc"],
    ["resume", "abc"],
    ["disable", "abc", "1"],
    ["restart", "abc", "1"],
    ["audit"],
]


def _line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    return lines[0]


@pytest.mark.parametrize("args", CLIENT_COMMANDS, ids=lambda args: " ".join(args[:2]))
def test_no_executive_says_so_first_and_how_to_get_one(args: list[str]) -> None:
    address = free_port_address()
    result = btexec(address, *args)
    assert result.status == 3, result
    assert _line(result.stderr).startswith(
        f"btexec {args[0]}: cannot reach the executive at {address}: {WAY_OUT}"
    )


def test_executive_is_another_name_for_address() -> None:
    elsewhere, there = free_port_address(), free_port_address()
    result = btexec(elsewhere, "ops", "--executive", there)  # BTEXEC_ADDRESS is `elsewhere`
    assert result.status == 3
    assert f"cannot reach the executive at {there}:" in _line(result.stderr)


@pytest.fixture(scope="module")
def bare_executive() -> Iterator[ServerProcess]:
    """An executive started with no skill server: skills come by `skills register`."""
    with started(executive_argv(extra=["--no-world"])) as server:
        yield server


def test_skills_register_adds_a_skill_server_at_run_time(bare_executive: ServerProcess) -> None:
    address = bare_executive.address
    before = btexec(address, "run", str(TREES / "greet.json"))
    assert before.status != 0  # no skill server yet: its skills' types are unknown
    with started(skill_server_argv("basic.py")) as skills:
        registered = btexec(address, "skills", "register", skills.address)
        assert registered.status == 0, registered.stderr
        (line,) = registered.lines
        assert line.startswith(f"registered {skills.address} (SERVING): ")
        assert "echo" in line.split(": ", 1)[1].split(", ")
        listed = btexec(address, "skills", "--servers", "--json")
        rows = [json.loads(row) for row in listed.lines]
        assert [(row["address"], row["state"]) for row in rows] == [(skills.address, "SERVING")]
        ran = btexec(address, "run", str(TREES / "greet.json"))
        assert ran.status == 0, ran.stderr


def test_skills_register_refusals_are_one_line(bare_executive: ServerProcess) -> None:
    address = bare_executive.address
    missing = btexec(address, "skills", "register")
    assert missing.status == 2
    assert "register needs the skill server's ADDRESS" in _line(missing.stderr)
    bad = btexec(address, "skills", "register", "no port here")
    assert bad.status == 3 and "INVALID_ARGUMENT: address:" in _line(bad.stderr)
    timeout = btexec(address, "skills", "register", "127.0.0.1:1", "--timeout", "0")
    assert timeout.status == 2 and "--timeout must be more than 0" in _line(timeout.stderr)
    nobody = free_port_address()  # the executive is there; the skill server is not
    gone = btexec(address, "skills", "register", nobody, "--timeout", "1")
    assert gone.status == 3
    line = _line(gone.stderr)
    assert f"the executive at {address} is unavailable: skill server {nobody}" in line
    assert "cannot reach the executive" not in line


def test_a_missing_blackboard_key_lists_the_keys_there_are(executive: ServerProcess) -> None:
    address = executive.address
    ran = btexec(address, "run", str(TREES / "greet.json"))
    assert ran.status == 0, ran.stderr
    name = ran.stdout.split(":", 1)[0]
    missing = btexec(address, "blackboard", name, "greting")
    assert missing.status == 3
    line = _line(missing.stderr)
    assert f"no blackboard key 'greting' in {name}; its keys: greeting" in line, line
    empty = start(address, sleep_tree(0.0, name="writes nothing"))
    btexec(address, "events", empty)  # follows it to the end
    nothing = btexec(address, "blackboard", empty, "anything")
    assert "; the blackboard is empty" in _line(nothing.stderr)
    unknown = btexec(address, "blackboard", "operations/nope", "greeting")
    assert "its keys" not in _line(unknown.stderr) and "nope" in unknown.stderr


def test_ops_names_trees_built_in_python(executive: ServerProcess) -> None:
    with connect(executive.address) as solution:
        skills, run = solution.skills, solution.executive.run
        line = inspect.currentframe().f_lineno + 1  # type: ignore[union-attr]
        unnamed = run(BT.Sequence([BT.Task(skills.noop()), BT.Task(skills.noop())]))
        named = run(BT.Sequence([BT.Task(skills.noop())], name="pick and place"))
        task = run(skills.noop())
    assert (
        unnamed.metadata.behavior_tree.name == f"Sequence from {__name__.rsplit('.')[-1]}.py:{line}"
    )
    assert named.metadata.behavior_tree.name == "pick and place"
    assert task.metadata.behavior_tree.name == "noop"  # a Task is named after its skill
    listed = btexec(executive.address, "ops", "--json")
    assert listed.status == 0, listed.stderr
    trees = {row["operation"]: row["tree"] for row in map(json.loads, listed.lines)}
    assert trees[unnamed.name] == unnamed.metadata.behavior_tree.name
    assert trees[named.name] == "pick and place"

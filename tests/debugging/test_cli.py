"""The debugging commands against real processes: `btexec run FILE --step`, `break`, `step`,
`resume`, `disable`, `restart`, with the example tree examples/trees/debugging/."""

from __future__ import annotations

import subprocess

from tests.integration.conftest import Cell
from tests.support.processes import BTEXEC, REPO
from tests.surfaces.cli_support import TREES, btexec, cli_env

EXAMPLE = TREES / "debugging" / "pick_and_place.json"


def _run_step(cell: Cell, answers: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [BTEXEC, "run", str(EXAMPLE), "--step"],
        env=cli_env(cell.executive.address),
        input=answers,
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )


def test_a_session_stepping_stopping_at_breakpoints_and_restarting(cell: Cell) -> None:
    # Enter twice: from the Sequence's stop to approach's, then to grip's (its BEFORE
    # breakpoint and the step are one stop); c: grip fails (its first call, a real fault).
    done = _run_step(cell, "\n\nc\n")
    out = done.stdout
    assert done.returncode == 1, done.stderr
    name = out.split(":", 1)[0]
    stops = [line.split(" SUSPENDED at ", 1)[1] for line in out.splitlines() if " at " in line]
    assert stops == [
        "'pick and place' (root:1): step",
        "'approach' (root:2): step",
        "'grip' (root:3): breakpoint BEFORE",
    ]
    assert out.splitlines()[-1] == f"{name} FAILED"
    restarted = btexec(cell.executive.address, "restart", name, "grip")
    assert restarted.status == 0, restarted.stderr
    assert restarted.lines[0] == f"{name}: execution 2 from grip"
    assert restarted.lines[-1] == f"{name} SUSPENDED at 'grip' (root:3): breakpoint BEFORE"
    assert any("'approach'" in line and "counted as done" in line for line in restarted.lines)
    again = btexec(cell.executive.address, "restart", name, "grip")  # from SUSPENDED, too
    assert again.status == 0, again.stderr
    assert again.lines[0] == f"{name}: execution 3 from grip"
    assert again.lines[-1] == f"{name} SUSPENDED at 'grip' (root:3): breakpoint BEFORE"
    placed = btexec(cell.executive.address, "resume", name)  # grip's second call succeeds
    assert placed.lines[-1] == f"{name} SUSPENDED at 'place' (root:4): breakpoint AFTER"
    assert any("'grip' RUNNING -> SUCCEEDED" in line for line in placed.lines)
    listed = btexec(cell.executive.address, "break", name, "--list")
    assert listed.lines == ["root:3 BEFORE (decorator)", "root:4 AFTER (decorator)"]
    enabled = btexec(cell.executive.address, "disable", name, "log to the cloud", "--enable")
    assert enabled.status == 0, enabled.stderr
    resumed = btexec(cell.executive.address, "resume", name)
    assert resumed.lines[-1] == f"{name} SUCCEEDED"
    assert any("'log to the cloud' RUNNING -> SUCCEEDED" in line for line in resumed.lines)


def test_break_step_and_disable_on_a_live_operation(cell: Cell) -> None:
    done = _run_step(cell, "q\n")  # stops before the root; q cancels
    assert done.stdout.splitlines()[-1].endswith("CANCELED"), done.stdout
    name = done.stdout.split(":", 1)[0]
    address = cell.executive.address
    missing = btexec(address, "break", name, "99")
    assert missing.status == 2 and "no node 99 in tree 'root'" in missing.stderr
    step = btexec(address, "step", name)
    assert step.status == 2 and "is CANCELED" in step.stderr
    nameless = btexec(address, "disable", name, "no such node")
    assert nameless.status == 2 and "no node named 'no such node'" in nameless.stderr
    added = btexec(address, "break", name, "approach", "--after")
    assert added.lines == [f"{name}: AFTER breakpoint on root:2"]
    removed = btexec(address, "break", name, "root:2", "--after", "--delete")
    assert removed.lines == [f"{name}: deleted the AFTER breakpoint on root:2"]

"""docs/debugging.md's grpcurl section, run: every command verbatim against a real executive
(TLS and tokens, as docs/grpcurl.md), with the conventions and helpers of its own test."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support.processes import REPO, ServerProcess, skill_server_argv, started
from tests.surfaces.doc_commands import extract, mismatch
from tests.surfaces.test_grpcurl_doc import _environment, _run
from tests.surfaces.test_grpcurl_doc import secure_executive as secure_executive  # fixture

DOC = REPO / "docs" / "debugging.md"
COMMANDS = extract(DOC)
EXAMPLE = Path("examples") / "trees" / "debugging" / "pick_and_place.json"


@pytest.fixture(scope="module")
def skill_server() -> Iterator[ServerProcess]:
    with started(skill_server_argv("basic.py")) as server:
        yield server


def test_the_section_covers_the_debugging_rpcs() -> None:
    text = "\n".join(command.text for command in COMMANDS)
    for rpc in (
        "ListBreakpoints",
        "CreateBreakpoint",
        "DeleteAllBreakpoints",
        "SetNodeExecutionSettings",
        "RESUME_MODE_STEP",
        "recovery_nodes",
    ):
        assert rpc in text, f"docs/debugging.md has no command with {rpc!r}"


def test_every_command_of_the_section(secure_executive: object, tmp_path: Path) -> None:
    env = _environment(tmp_path, secure_executive)  # type: ignore[arg-type]
    work = tmp_path / "work"
    (work / EXAMPLE).parent.mkdir(parents=True)
    shutil.copy(REPO / EXAMPLE, work / EXAMPLE)
    for command in COMMANDS:
        where = f"docs/debugging.md:{command.line}: {command.text.splitlines()[0]}"
        status, output, value = _run(command, env, work)
        assert status == command.exit_status, (
            f"{where}\nexit status {status}, expected {command.exit_status}; output:\n{output}"
        )
        if command.assigns is not None:
            assert value and value != "null", f"{where}\nset {command.assigns} to {value!r}"
            env[command.assigns] = value
        problem = mismatch(command, output)
        assert problem is None, f"{where}\n{problem}; output:\n{output}"

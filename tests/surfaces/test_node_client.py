"""examples/node: a Node.js client (@grpc/grpc-js + proto-loader, .proto files only) runs a tree.

The script is installed from the npm registry with `npm ci` (the lock file pins
every package) in a temporary copy, so the checkout is left as it was. No npm,
no registry: the test fails, it does not skip.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from btexec.v1 import executive_pb2 as ex

from tests.support.processes import REPO, ServerProcess

from .cli_support import executive_stub, free_port_address, run_metadata

EXAMPLE = REPO / "examples" / "node"


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of examples/node with its packages installed by `npm ci`."""
    npm, node = shutil.which("npm"), shutil.which("node")
    assert npm and node, "node and npm are needed (Debian packages nodejs, npm)"
    work = tmp_path_factory.mktemp("node")
    for name in ("package.json", "package-lock.json", "watch.js"):
        shutil.copy(EXAMPLE / name, work / name)
    done = subprocess.run(
        [npm, "ci", "--no-audit", "--no-fund", "--loglevel=error"],
        cwd=work,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, f"npm ci failed:\n{done.stdout}\n{done.stderr}"
    assert (work / "node_modules" / "@grpc" / "grpc-js").is_dir()
    return work


def test_the_node_script_creates_starts_and_watches_an_operation(
    executive: ServerProcess, installed: Path
) -> None:
    work = installed
    env = dict(
        os.environ,
        BTEXEC_PROTOS=str(REPO / "protos"),
        BTEXEC_PROTO_DEPS=str(REPO / "build" / "proto-deps"),
    )
    done = subprocess.run(
        ["node", "watch.js", executive.address],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, f"{done.stdout}\n{done.stderr}"
    lines = done.stdout.splitlines()
    assert re.fullmatch(rf"executive {executive.address}: \d+ skills \(.*echo.*sleep.*\)", lines[0])
    name = re.fullmatch(r"created (operations/\w+)", lines[1])
    assert name, lines[1]
    events = [line for line in lines if line.startswith("event ")]
    assert [int(line.split()[1]) for line in events] == list(range(1, len(events) + 1))
    assert "event 9 node 3 'nap' RUNNING -> SUCCEEDED" in events
    assert events[-1].endswith("operation SUCCEEDED")
    assert 'blackboard greeting.text = "hello from node" (string)' in lines
    assert lines[-1] == f"result {name.group(1)} SUCCEEDED"
    with executive_stub(executive.address) as stub:
        operation = stub.GetOperation(ex.GetOperationRequest(name=name.group(1)), timeout=10)
    assert run_metadata(operation).state == ex.OPERATION_STATE_SUCCEEDED
    assert run_metadata(operation).behavior_tree.name == "hello from node"


def test_the_node_script_reports_an_unreachable_executive(installed: Path) -> None:
    work = installed
    done = subprocess.run(
        ["node", "watch.js", free_port_address()],
        cwd=work,
        env=dict(
            os.environ,
            BTEXEC_PROTOS=str(REPO / "protos"),
            BTEXEC_PROTO_DEPS=str(REPO / "build" / "proto-deps"),
        ),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 2
    assert done.stderr.startswith("watch.js: ListSkills: UNAVAILABLE")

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

from tests.support.processes import BTEXEC, REPO, ServerProcess, executive_argv, started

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


def _watch(work: Path, address: str, **extra: str) -> subprocess.CompletedProcess[str]:
    """node watch.js ADDRESS, with the checkout's protos and `extra` environment variables."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("BTEXEC_")}
    env.update(
        BTEXEC_PROTOS=str(REPO / "protos"),
        BTEXEC_PROTO_DEPS=str(REPO / "build" / "proto-deps"),
        **extra,
    )
    return subprocess.run(
        ["node", "watch.js", address],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_the_node_script_creates_starts_and_watches_an_operation(
    executive: ServerProcess, installed: Path
) -> None:
    done = _watch(installed, executive.address)
    assert done.returncode == 0, f"{done.stdout}\n{done.stderr}"
    _check_run(done, executive.address)
    with executive_stub(executive.address) as stub:
        operation = stub.GetOperation(ex.GetOperationRequest(name=_name(done)), timeout=10)
    assert run_metadata(operation).state == ex.OPERATION_STATE_SUCCEEDED
    assert run_metadata(operation).behavior_tree.name == "hello from node"


def _name(done: subprocess.CompletedProcess[str]) -> str:
    match = re.fullmatch(r"created (operations/\w+)", done.stdout.splitlines()[1])
    assert match, done.stdout
    return match.group(1)


def test_the_node_script_over_tls_with_a_token(
    skill_server: ServerProcess, installed: Path, tmp_path: Path
) -> None:
    kit = tmp_path / "dev"
    made = subprocess.run([BTEXEC, "dev-certs", str(kit)], capture_output=True, text=True)
    assert made.returncode == 0, made.stderr
    tokens = {
        f[0]: f[2] for f in (line.split() for line in made.stdout.splitlines()) if len(f) == 3
    }
    secure = [
        "--no-world",
        "--tls-cert",
        str(kit / "server.pem"),
        "--tls-key",
        str(kit / "server.key"),
        "--tokens",
        str(kit / "tokens"),
    ]
    with started(executive_argv(skill_server.address, extra=secure)) as executive:
        # By name: the certificate names localhost, and Node warns on a TLS name that is an IP.
        address = f"localhost:{executive.port}"
        ca = str(kit / "ca.pem")
        done = _watch(installed, address, BTEXEC_CA_CERT=ca, BTEXEC_TOKEN=tokens["operator"])
        assert done.returncode == 0, f"{done.stdout}\n{done.stderr}"
        _check_run(done, address)
        assert tokens["operator"] not in done.stdout + done.stderr
        no_token = _watch(installed, address, BTEXEC_CA_CERT=ca)
        assert no_token.returncode == 2
        assert no_token.stderr.startswith("watch.js: ListSkills: UNAUTHENTICATED"), no_token.stderr
        viewer = _watch(installed, address, BTEXEC_CA_CERT=ca, BTEXEC_TOKEN=tokens["viewer"])
        assert viewer.returncode == 2
        assert viewer.stderr.startswith("watch.js: CreateOperation: PERMISSION_DENIED")
        plaintext = _watch(installed, address, BTEXEC_TOKEN=tokens["operator"])
        assert plaintext.returncode == 2 and "UNAVAILABLE" in plaintext.stderr
    off_loopback = _watch(installed, "192.0.2.1:50051", BTEXEC_TOKEN=tokens["operator"])
    assert off_loopback.returncode == 2
    assert "a token is sent only over TLS or to loopback" in off_loopback.stderr


def _check_run(done: subprocess.CompletedProcess[str], address: str) -> None:
    """The script's output for a successful run of its tree at `address`."""
    lines = done.stdout.splitlines()
    assert re.fullmatch(rf"executive {address}: \d+ skills \(.*echo.*sleep.*\)", lines[0])
    name = _name(done)
    events = [line for line in lines if line.startswith("event ")]
    assert [int(line.split()[1]) for line in events] == list(range(1, len(events) + 1))
    assert any(re.fullmatch(r"event \d+ node 3 'nap' RUNNING -> SUCCEEDED", e) for e in events)
    assert any(
        re.fullmatch(r"event \d+ blackboard greeting written \(btexec.examples.v1.EchoResult\)", e)
        for e in events
    ), events
    assert events[-1].endswith("operation SUCCEEDED")
    assert 'blackboard greeting.text = "hello from node" (string)' in lines
    assert lines[-1] == f"result {name} SUCCEEDED"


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

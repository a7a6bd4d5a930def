"""Running `btexec` subcommands the way a person would, and reaching the executive directly."""

from __future__ import annotations

import os
import socket
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import grpc
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from btexec.v1 import executive_pb2_grpc
from google.longrunning import operations_pb2
from google.protobuf import json_format

from tests.support.cli import run_cli
from tests.support.processes import BTEXEC, REPO

TREES = REPO / "examples" / "trees"


@dataclass
class Result:
    status: int
    stdout: str
    stderr: str

    @property
    def lines(self) -> list[str]:
        return self.stdout.splitlines()


def cli_env(address: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("NO_COLOR", "FORCE_COLOR")}
    env.update(BTEXEC_ADDRESS=address, TERM="xterm-256color", COLUMNS="120")
    return env


def btexec(address: str, *args: str, cwd: Path = REPO) -> Result:
    """Runs `btexec ARGS` with stdout and stderr captured (so not a terminal), in this process
    (tests/support/cli.py: the same entry point and environment, without a second's start-up
    per call); `btexec_process` runs the real executable."""
    done = run_cli(args, env=cli_env(address), cwd=cwd)
    return Result(done.returncode, done.stdout, done.stderr)


def btexec_process(address: str, *args: str, timeout: float = 60, cwd: Path = REPO) -> Result:
    """Runs the installed `btexec ARGS` as a subprocess, stdout and stderr captured."""
    done = subprocess.run(
        [BTEXEC, *args],
        env=cli_env(address),
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
    )
    return Result(done.returncode, done.stdout, done.stderr)


def free_port_address() -> str:
    """An address nothing listens on (a port just released by the OS)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    return f"127.0.0.1:{port}"


def sleep_tree(seconds: float, name: str = "long nap") -> bt.BehaviorTree:
    return json_format.ParseDict(
        {
            "name": name,
            "root": {
                "id": 1,
                "name": "nap",
                "task": {
                    "call_behavior": {
                        "skill_id": "sleep",
                        "assignments": [
                            {"parameter_path": "seconds", "cel_expression": repr(float(seconds))}
                        ],
                    }
                },
            },
        },
        bt.BehaviorTree(),
    )


def write_tree(path: Path, tree: bt.BehaviorTree) -> Path:
    path.write_text(json_format.MessageToJson(tree, preserving_proto_field_name=True))
    return path


@contextmanager
def executive_stub(address: str) -> Iterator[executive_pb2_grpc.ExecutiveServiceStub]:
    with grpc.insecure_channel(address) as channel:
        yield executive_pb2_grpc.ExecutiveServiceStub(channel)


def run_metadata(operation: operations_pb2.Operation) -> ex.RunMetadata:
    meta = ex.RunMetadata()
    operation.metadata.Unpack(meta)
    return meta


def operation_state(address: str, name: str) -> tuple[int, int]:
    """(operation state, root node state) of an operation, once it is done."""
    with executive_stub(address) as stub:
        operation = stub.WaitOperation(ex.WaitOperationRequest(name=name), timeout=15)
    meta = run_metadata(operation)
    return meta.state, meta.behavior_tree.root.state


def start(address: str, tree: bt.BehaviorTree) -> str:
    with executive_stub(address) as stub:
        created = stub.CreateOperation(ex.CreateOperationRequest(behavior_tree=tree), timeout=10)
        stub.StartOperation(ex.StartOperationRequest(name=created.name), timeout=10)
    return str(created.name)

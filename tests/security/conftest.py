"""A development kit (CA, certificates, tokens) written by the real `btexec dev-certs`."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import grpc
import pytest

from tests.support.cli import run_cli
from tests.support.processes import BTEXEC, PYTHON, REPO


@dataclass(frozen=True)
class Kit:
    """The files of one `btexec dev-certs DIR` and the tokens it printed, by role."""

    directory: Path
    tokens: dict[str, str]
    output: str

    def path(self, name: str) -> str:
        return str(self.directory / name)

    def read(self, name: str) -> bytes:
        return (self.directory / name).read_bytes()

    def server_flags(self, mtls: bool = False) -> list[str]:
        flags = ["--tls-cert", self.path("server.pem"), "--tls-key", self.path("server.key")]
        return [*flags, "--tls-client-ca", self.path("ca.pem")] if mtls else flags

    def channel(self, address: str, client_cert: bool = False) -> grpc.Channel:
        credentials = grpc.ssl_channel_credentials(
            root_certificates=self.read("ca.pem"),
            private_key=self.read("client.key") if client_cert else None,
            certificate_chain=self.read("client.pem") if client_cert else None,
        )
        return grpc.secure_channel(address, credentials)


def bearer(token: str) -> tuple[tuple[str, str], ...]:
    return (("authorization", f"Bearer {token}"),)


def write_kit(directory: Path, *extra: str) -> Kit:
    done = subprocess.run(
        [BTEXEC, "dev-certs", str(directory), *extra],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=REPO,
    )
    assert done.returncode == 0, done.stderr
    tokens = {}
    for line in done.stdout.splitlines():
        fields = line.split()
        if len(fields) == 3 and fields[0] in ("viewer", "operator", "admin"):
            tokens[fields[0]] = fields[2]
    assert set(tokens) == {"viewer", "operator", "admin"}, done.stdout
    return Kit(directory, tokens, done.stdout)


@pytest.fixture(scope="session")
def kit(tmp_path_factory: pytest.TempPathFactory) -> Kit:
    """One kit for the whole run: its files are only read (a test adds its own certificates
    beside them, under new names), and each `dev-certs` is a process and key generation."""
    return write_kit(tmp_path_factory.mktemp("kit") / "dev")


@pytest.fixture(scope="session")
def other_kit(tmp_path_factory: pytest.TempPathFactory) -> Kit:
    """A second, unrelated CA: a client trusting it must not accept the first kit's server."""
    return write_kit(tmp_path_factory.mktemp("other") / "dev")


def tls_skill_server_argv(kit: Kit, mtls: bool = True, *extra: str) -> list[str]:
    """basic.py over TLS; with mTLS, ExecuteSkill only for the executive's certificate."""
    script = str(REPO / "examples" / "skills" / "basic.py")
    argv = [PYTHON, script, "--listen", "127.0.0.1:0", *kit.server_flags(mtls), *extra]
    return [*argv, "--allow-client-subject", "btexec-executive"] if mtls else argv


def cli(args: Sequence[str], env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """`btexec ARGS` in this process (tests/support/cli.py), with `env` over os.environ as
    `run` gives it: the credential flags and variables are read by the same code."""
    return run_cli(args, env={**os.environ, **(env or {})})


def run(
    argv: Sequence[str], timeout: float = 60, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    full_env = {**os.environ, **(env or {})}
    return subprocess.run(
        list(argv), capture_output=True, text=True, timeout=timeout, cwd=REPO, env=full_env
    )

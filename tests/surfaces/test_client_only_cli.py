"""`pip install btexec-client` alone gives a working `btexec ops` against a remote executive.

A fresh venv (``python -m venv --without-pip``) gets wheels of exactly two distributions
built from this tree, btexec-api (protos/) and btexec-client (client/), installed with
``--no-deps`` by .venv's pip (``pip --python``: the new venv needs no pip of its own). Their
third-party dependencies are not downloaded (the tests run offline): the closure of what the two
pyproject.toml files declare (grpcio, protobuf, rich, ... and what those require), read from
.venv's installed metadata, is linked file by file into one folder that a .pth file puts on the
venv's path. So the venv holds the declared dependencies and nothing else: not btexec-server,
not PyBullet, not the other btexec packages (a .pth pointing at .venv's whole site-packages
would let an undeclared import pass, and would expose the server's metadata). A dependency
missing from client/pyproject.toml fails here with its ImportError.

The executive is the usual one (.venv's `btexec serve`, tests/surfaces/conftest.py); the
venv's `btexec` runs a tree on it and lists it with `ops --executive ADDR`, the same table as
.venv's `btexec ops`, and answers `serve` (and the other server parts) with one line.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from collections.abc import Iterator
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement

from tests.support.processes import BTEXEC, REPO, ServerProcess

from .cli_support import TREES

DISTRIBUTIONS = {"btexec-api": "protos", "btexec-client": "client"}
NOT_INSTALLED = (
    "btexec serve: needs the btexec server, which is not installed here (pip install btexec-server)"
)


@dataclass
class ClientVenv:
    python: Path
    btexec: Path

    def run(self, *args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            [str(self.btexec), *args],
            capture_output=True,
            text=True,
            timeout=120,
            cwd=cwd,
            env=_clean_env(),
        )


def _clean_env() -> dict[str, str]:
    """No PYTHONPATH or address from the test's own environment; COLUMNS fixed for tables."""
    keep = ("PATH", "HOME", "LANG", "LC_ALL", "TMPDIR")
    return {**{k: os.environ[k] for k in keep if k in os.environ}, "COLUMNS": "120"}


def _third_party_closure() -> list[metadata.Distribution]:
    """The installed distributions btexec-api and btexec-client need, transitively: what their
    pyproject.toml files declare (not .venv's possibly older metadata of them), and so on."""
    wanted = [
        Requirement(text)
        for folder in DISTRIBUTIONS.values()
        for text in tomllib.loads((REPO / folder / "pyproject.toml").read_text())["project"][
            "dependencies"
        ]
    ]
    found: dict[str, metadata.Distribution] = {}
    while wanted:
        requirement = wanted.pop()
        if requirement.marker is not None and not requirement.marker.evaluate({"extra": ""}):
            continue
        key = re.sub(r"[-_.]+", "-", requirement.name).lower()
        if key in found or key in DISTRIBUTIONS:
            continue
        distribution = metadata.distribution(requirement.name)
        assert distribution.version in requirement.specifier or not requirement.specifier, (
            f".venv's {requirement.name} {distribution.version} does not meet {requirement}"
        )
        found[key] = distribution
        wanted += [Requirement(text) for text in distribution.requires or []]
    return list(found.values())


def _link_dependencies(farm: Path) -> None:
    """Links each file of each dependency into ``farm``."""
    for distribution in _third_party_closure():
        for file in distribution.files or []:
            if file.parts[0] == ".." or "__pycache__" in file.parts:
                continue  # scripts outside site-packages, bytecode
            target = farm / file
            target.parent.mkdir(parents=True, exist_ok=True)
            if not target.exists():
                target.symlink_to(Path(str(distribution.locate_file(file))).resolve())


@pytest.fixture(scope="module")
def client_venv(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ClientVenv]:
    root = tmp_path_factory.mktemp("client-only")
    venv = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    # Wheels built from copies, so the build leaves nothing in the tree.
    wheels = root / "wheels"
    for folder in DISTRIBUTIONS.values():
        source = root / "src" / folder
        shutil.copytree(
            REPO / folder,
            source,
            ignore=shutil.ignore_patterns("__pycache__", "*.egg-info", "build"),
        )
        build = ["wheel", "-q", "--no-deps", "--no-build-isolation", "--wheel-dir", str(wheels)]
        subprocess.run(
            [sys.executable, "-m", "pip", *build, str(source)],
            check=True,
            cwd=root,
        )
    install = ["--python", str(python), "install", "-q", "--no-deps", "--no-index"]
    subprocess.run(
        [sys.executable, "-m", "pip", *install, *map(str, sorted(wheels.glob("*.whl")))],
        check=True,
        cwd=root,
    )
    site = subprocess.run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    farm = root / "dependencies"
    _link_dependencies(farm)
    (Path(site) / "btexec-client-dependencies.pth").write_text(f"{farm}\n")
    yield ClientVenv(python, venv / "bin" / "btexec")


def test_the_venv_holds_the_client_and_not_the_server(client_venv: ClientVenv) -> None:
    probe = (
        "import importlib.util as u, importlib.metadata as m\n"
        "names = ['btexec.client.cli', 'btexec.v1', 'btexec.server', 'btexec.world',"
        " 'btexec.skills', 'pybullet']\n"
        "print(*[n for n in names if u.find_spec(n) is not None])\n"
        "print(*sorted(d.metadata['Name'] for d in m.distributions()"
        " if d.metadata['Name'].startswith('btexec')))\n"
    )
    done = subprocess.run(
        [str(client_venv.python), "-c", probe],
        capture_output=True,
        text=True,
        check=True,
        env=_clean_env(),
        cwd=client_venv.python.parents[2],
    )
    assert done.stdout.splitlines() == ["btexec.client.cli btexec.v1", "btexec-api btexec-client"]


def test_btexec_ops_against_a_remote_executive(
    client_venv: ClientVenv, executive: ServerProcess, tmp_path: Path
) -> None:
    ran = client_venv.run(
        "run", "--executive", executive.address, str(TREES / "greet.json"), cwd=tmp_path
    )
    assert ran.returncode == 0, ran.stderr
    operation = re.search(r"operations/[\w-]+", ran.stdout + ran.stderr)
    assert operation is not None, ran.stdout + ran.stderr
    ops = client_venv.run("ops", "--executive", executive.address, cwd=tmp_path)
    assert ops.returncode == 0, ops.stderr
    assert ops.stdout.splitlines()[0].split("\t")[:3] == ["OPERATION", "STATE", "TREE"]
    row = next(line for line in ops.stdout.splitlines() if operation.group(0) in line)
    assert row.split("\t")[1] == "SUCCEEDED"
    # The same answer as the full install's `btexec ops`.
    full = subprocess.run(
        [BTEXEC, "ops", "--executive", executive.address],
        capture_output=True,
        text=True,
        timeout=120,
        env=_clean_env(),
        cwd=tmp_path,
    )
    assert full.returncode == 0, full.stderr
    assert ops.stdout == full.stdout


def test_server_subcommands_say_the_server_is_not_installed(
    client_venv: ClientVenv, tmp_path: Path
) -> None:
    serve = client_venv.run("serve", "--listen", "127.0.0.1:0", cwd=tmp_path)
    assert (serve.returncode, serve.stdout, serve.stderr) == (2, "", NOT_INSTALLED + "\n")
    for command in ("web", "dev-certs"):
        done = client_venv.run(command, "--help", cwd=tmp_path)
        assert done.returncode == 2
        assert done.stderr == NOT_INSTALLED.replace("serve", command, 1) + "\n"
    fleet = client_venv.run("ops", "--db", "postgresql://nobody@127.0.0.1:1/x", cwd=tmp_path)
    assert fleet.returncode == 2
    assert fleet.stderr.splitlines() == [
        "btexec ops: --db reads a fleet's PostgreSQL record, which needs the btexec server: "
        "pip install btexec-server (or ask an executive: drop --db)"
    ]
    listed = client_venv.run("--help", cwd=tmp_path)
    assert listed.returncode == 0
    assert re.search(r"serve\s+start the executive \(needs btexec-server", listed.stdout)

"""Fixtures for the operator surfaces: a real executive in front of the example skill server,
shared by the package's modules (each test makes and reads its own operations)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.support.processes import ServerProcess, executive_argv, skill_server_argv, started


@pytest.fixture(scope="package")
def skill_server() -> Iterator[ServerProcess]:
    with started(skill_server_argv("basic.py")) as server:
        yield server


@pytest.fixture(scope="package")
def executive(skill_server: ServerProcess) -> Iterator[ServerProcess]:
    """`btexec serve` (no world: these tests need skills, not PyBullet) on a free port."""
    with started(executive_argv(skill_server.address, extra=["--no-world"])) as server:
        yield server

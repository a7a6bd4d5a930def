"""Fixtures for the operator surfaces: a real executive in front of the example skill server."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.support.processes import ServerProcess, executive_argv, skill_server_argv, started


@pytest.fixture(scope="module")
def skill_server() -> Iterator[ServerProcess]:
    with started(skill_server_argv("basic.py")) as server:
        yield server


@pytest.fixture(scope="module")
def executive(skill_server: ServerProcess) -> Iterator[ServerProcess]:
    """`btexec serve` (no world: these tests need skills, not PyBullet) on a free port."""
    with started(executive_argv(skill_server.address, extra=["--no-world"])) as server:
        yield server

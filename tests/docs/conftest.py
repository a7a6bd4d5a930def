"""One executive (with its PyBullet world) in front of the basic skill server, shared by the
documents' tests that run trees on it (docs/nodes.md, docs/debugging.md): each runs its own
operations, and starting the pair per module cost seconds each."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.support.processes import ServerProcess, executive_argv, skill_server_argv, started


@pytest.fixture(scope="package")
def basic_executive() -> Iterator[ServerProcess]:
    with (
        started(skill_server_argv("basic.py")) as skills,
        started(executive_argv(skills.address)) as executive,
    ):
        yield executive

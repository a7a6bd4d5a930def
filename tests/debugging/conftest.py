"""Real processes for the debugging tests: one example skill server, one executive, shared by
the package's modules (each test makes its own operations; starting the pair per module cost
seconds each; a test that needs another executive starts its own)."""

from __future__ import annotations

from collections.abc import Iterator

import grpc
import pytest

from tests.integration.conftest import Cell
from tests.support.processes import executive_argv, skill_server_argv, started


@pytest.fixture(scope="package")
def cell() -> Iterator[Cell]:
    with (
        started(skill_server_argv()) as skills,
        started(executive_argv(skills.address, extra=["--no-world"])) as executive,
        grpc.insecure_channel(executive.address) as channel,
    ):
        yield Cell(skills, executive, channel)

"""Fleet tests: real executives on one real PostgreSQL record (tests/support/postgres.py)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.support.postgres import postgres_server, postgres_url
from tests.support.processes import ServerProcess, skill_server_argv, started

__all__ = ["postgres_server", "postgres_url"]  # fixtures, for pytest


@pytest.fixture(scope="module")
def skills() -> Iterator[ServerProcess]:
    with started(skill_server_argv()) as server:
        yield server

"""Fixtures for the browser tests: chromium, and real processes (skill servers, an executive
with the PyBullet world, `btexec web`)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from tests.support.processes import ServerProcess, executive_argv, skill_server_argv, started
from tests.web.browser import (
    CHROMIUM,
    CHROMIUM_ARGS,
    FIGURES,
    SKIPPED,
    require_chromium,
    web_process,
)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    require_chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield chromium
        finally:
            chromium.close()


@pytest.fixture(scope="module")
def skills() -> Iterator[ServerProcess]:
    with started(skill_server_argv("basic.py")) as server:
        yield server


@pytest.fixture(scope="module")
def robot() -> Iterator[ServerProcess]:
    with started(skill_server_argv("robot.py")) as server:
        yield server


@pytest.fixture(scope="module")
def executive(skills: ServerProcess) -> Iterator[ServerProcess]:
    """`btexec serve` with the world, the basic skill server, an in-memory record."""
    with started(executive_argv(skills.address), ready_timeout=60) as server:
        yield server


@pytest.fixture(scope="module")
def cell(robot: ServerProcess) -> Iterator[ServerProcess]:
    """The pick-and-place cell: an executive with the world and the robot skill server (the
    basic server offers some of the same skill ids, so it has an executive of its own)."""
    with started(executive_argv(robot.address), ready_timeout=60) as server:
        yield server


@pytest.fixture(scope="module")
def web(executive: ServerProcess) -> Iterator[ServerProcess]:
    with web_process(executive.address) as server:
        yield server


def pytest_terminal_summary(terminalreporter: Any) -> None:
    """`make test` says when the browser tests did not run, and how to make them run."""
    if SKIPPED:
        terminalreporter.write_line(SKIPPED[0], yellow=True)
    for line in FIGURES:
        terminalreporter.write_line(f"btexec web: {line}")

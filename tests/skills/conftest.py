"""Skill server processes for the skills tests, and helpers to watch their logs."""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from collections.abc import AsyncIterator, Iterator
from contextlib import contextmanager

import grpc
import pytest
from btexec.v1 import skill_pb2_grpc

from tests.support.processes import PYTHON, REPO, ServerProcess, skill_server_argv, started

EXTRA_SKILLS = str(REPO / "tests" / "skills" / "extra_skills.py")


def extra_skills_argv(*extra: str) -> list[str]:
    return [PYTHON, EXTRA_SKILLS, "--listen", "127.0.0.1:0", *extra]


@pytest.fixture(scope="module")
def basic_server() -> Iterator[ServerProcess]:
    """examples/skills/basic.py, logging at DEBUG so tests can see skills start and stop."""
    with started(skill_server_argv("basic.py", "--log-level", "debug")) as server:
        yield server


@pytest.fixture(scope="module")
def extra_server() -> Iterator[ServerProcess]:
    with started(extra_skills_argv("--log-level", "debug")) as server:
        yield server


@pytest.fixture
async def basic_stub(
    basic_server: ServerProcess,
) -> AsyncIterator[skill_pb2_grpc.SkillServiceAsyncStub]:
    async with grpc.aio.insecure_channel(basic_server.address) as channel:
        yield skill_pb2_grpc.SkillServiceStub(channel)


@pytest.fixture
async def extra_stub(
    extra_server: ServerProcess,
) -> AsyncIterator[skill_pb2_grpc.SkillServiceAsyncStub]:
    async with grpc.aio.insecure_channel(extra_server.address) as channel:
        yield skill_pb2_grpc.SkillServiceStub(channel)


async def wait_for_output(server: ServerProcess, *parts: str, within: float) -> None:
    """Waits until the server has printed a line containing every one of `parts`. Fails after
    `within` seconds, showing what it printed: `within` is a deadline for an event that is
    due, never a measurement (give it room for a loaded machine)."""
    deadline = time.monotonic() + within
    while True:
        if any(all(part in line for part in parts) for line in list(server.output)):
            return
        if time.monotonic() > deadline:
            printed = "".join(server.output[-20:])
            pytest.fail(f"no line with {parts} within {within} s; last output:\n{printed}")
        await asyncio.sleep(0.005)


# A skill's wait that only a cancellation can end within a test: a stop seen before its
# deadline (CANCEL_SEEN_WITHIN) then shows the cancellation reached the skill, on any machine.
ONLY_CANCELLATION_ENDS = 3600.0
CANCEL_SEEN_WITHIN = 60.0


class BlackHole:
    """A listening socket that accepts connections and never answers: a registration to it
    can only end at its deadline. `dialed` is set once something connected."""

    def __init__(self) -> None:
        self._socket = socket.socket()
        self._socket.bind(("127.0.0.1", 0))
        self._socket.listen(16)
        self.address = f"127.0.0.1:{self._socket.getsockname()[1]}"
        self.dialed = threading.Event()
        self.accepted: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                connection, _ = self._socket.accept()
            except OSError:  # closed
                return
            self.accepted.append(connection)
            self.dialed.set()

    def close(self) -> None:
        self._socket.close()
        for connection in self.accepted:
            connection.close()


@contextmanager
def black_holes(count: int) -> Iterator[list[BlackHole]]:
    holes = [BlackHole() for _ in range(count)]
    try:
        yield holes
    finally:
        for hole in holes:
            hole.close()

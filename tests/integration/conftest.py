"""Real processes: one example skill server and one executive for the package's modules
(each test makes its own operations; a test that kills or restarts a server, or needs other
flags, starts its own)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import grpc
import pytest
from btexec.v1 import (
    blackboard_pb2_grpc,
    executive_pb2_grpc,
    skill_pb2_grpc,
)

from tests.support.processes import ServerProcess, executive_argv, skill_server_argv, started


@dataclass
class Cell:
    skills: ServerProcess
    executive: ServerProcess
    channel: grpc.Channel

    @property
    def ops(self) -> executive_pb2_grpc.ExecutiveServiceStub:
        return executive_pb2_grpc.ExecutiveServiceStub(self.channel)

    @property
    def board(self) -> blackboard_pb2_grpc.BlackboardServiceStub:
        return blackboard_pb2_grpc.BlackboardServiceStub(self.channel)

    @property
    def registry(self) -> skill_pb2_grpc.SkillRegistryStub:
        return skill_pb2_grpc.SkillRegistryStub(self.channel)


@pytest.fixture(scope="package")
def cell() -> Iterator[Cell]:
    with (
        started(skill_server_argv()) as skills,
        started(
            executive_argv(skills.address, extra=["--no-world", "--max-depth", "20"])
        ) as executive,
        grpc.insecure_channel(executive.address) as channel,
    ):
        yield Cell(skills, executive, channel)

"""Publishing a skill: its Skill message with the descriptors a client needs to build the
parameter and return classes in its own descriptor pool."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from btexec.skills.definition import SkillDefinition
from btexec.v1 import skill_pb2
from google.protobuf import any_pb2, descriptor_pb2
from google.protobuf.message import Message


def file_descriptor_set(messages: Iterable[type[Message]]) -> descriptor_pb2.FileDescriptorSet:
    """The files defining the `messages` classes and everything they import, each file once,
    every file after its dependencies (so a pool can Add them in order)."""
    ordered: list[Any] = []
    seen: set[str] = set()

    def visit(file: Any) -> None:  # a FileDescriptor (python or upb)
        if file.name in seen:
            return
        seen.add(file.name)
        for dependency in file.dependencies:
            visit(dependency)
        ordered.append(file)

    for message in messages:
        visit(message.DESCRIPTOR.file)
    result = descriptor_pb2.FileDescriptorSet()
    for file in ordered:
        file.CopyToProto(result.file.add())
    return result


def describe(definition: SkillDefinition) -> skill_pb2.Skill:
    """The Skill message DescribeSkills publishes for one definition."""
    defaults = any_pb2.Any()
    defaults.Pack(definition.default_parameters())
    return skill_pb2.Skill(
        id=definition.name,
        description=definition.description,
        parameter_type=definition.parameters.DESCRIPTOR.full_name,
        return_type=definition.returns.DESCRIPTOR.full_name,
        file_descriptor_set=file_descriptor_set([definition.parameters, definition.returns]),
        default_parameters=defaults,
        error_codes=[error.proto() for error in definition.errors],
        resources=[slot.proto() for slot in definition.resources],
    )

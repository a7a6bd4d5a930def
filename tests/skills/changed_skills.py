"""A skill server that offers `echo` with a different version of the file basic.py's `echo`
uses (EchoParams gains a field): what a skill server restarted after an incompatible
change to its .proto sends. The executive cannot load both versions into one pool.

    .venv/bin/python tests/skills/changed_skills.py --listen 127.0.0.1:0
"""

from __future__ import annotations

from btexec.examples.v1 import basic_pb2
from btexec.skills import SkillContext, main, skill
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message


def _changed_echo_params() -> type[Message]:
    file = descriptor_pb2.FileDescriptorProto()
    basic_pb2.DESCRIPTOR.CopyToProto(file)
    echo_params = next(m for m in file.message_type if m.name == "EchoParams")
    echo_params.field.add(
        name="added_in_v2",
        number=99,
        type=descriptor_pb2.FieldDescriptorProto.TYPE_STRING,
        label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL,
    )
    pool = descriptor_pool.DescriptorPool()
    for dependency in basic_pb2.DESCRIPTOR.dependencies:
        dependency_file = descriptor_pb2.FileDescriptorProto()
        dependency.CopyToProto(dependency_file)
        pool.Add(dependency_file)
    pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(echo_params_name()))


def echo_params_name() -> str:
    return basic_pb2.EchoParams.DESCRIPTOR.full_name


EchoParams = _changed_echo_params()


@skill(parameters=EchoParams, returns=EchoParams)
async def echo(params: Message, context: SkillContext) -> Message:
    """Returns its parameters."""
    return params


if __name__ == "__main__":
    main([echo])

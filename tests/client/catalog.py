"""A skills catalog for unit tests, built from a ListSkillsResponse with real descriptors.

The test messages are written as a FileDescriptorProto (the form a skill server
publishes); dio_read_input returns the well-known google.protobuf.ListValue and
describe_failure returns btexec.v1.NodeFailure, both from their own descriptors.
"""

from __future__ import annotations

from btexec.client.skills import Skills
from btexec.v1 import executive_pb2, skill_pb2
from google.protobuf import (
    any_pb2,
    descriptor_pb2,
    duration_pb2,
    struct_pb2,
    timestamp_pb2,
    wrappers_pb2,
)

F = descriptor_pb2.FieldDescriptorProto
PACKAGE = "test.skills.v1"


def _field(
    name: str, number: int, kind: int, *, repeated: bool = False, type_name: str = ""
) -> descriptor_pb2.FieldDescriptorProto:
    field = F(
        name=name,
        number=number,
        type=kind,  # type: ignore[arg-type]
        label=F.LABEL_REPEATED if repeated else F.LABEL_OPTIONAL,
    )
    if type_name:
        field.type_name = type_name
    return field


def _file() -> descriptor_pb2.FileDescriptorProto:
    file = descriptor_pb2.FileDescriptorProto(
        name="test/skills/v1/test.proto",
        package=PACKAGE,
        syntax="proto3",
        # struct.proto is left out of the set on purpose: the registry takes a well-known
        # file missing from a set from the default pool.
        dependency=[
            "google/protobuf/timestamp.proto",
            "google/protobuf/wrappers.proto",
            "google/protobuf/duration.proto",
            "google/protobuf/struct.proto",
        ],
    )
    mode = file.enum_type.add(name="Mode")
    mode.value.add(name="MODE_UNSPECIFIED", number=0)
    mode.value.add(name="MODE_FAST", number=1)
    messages = {
        "EchoParams": [
            _field("text", 1, F.TYPE_STRING),
            _field("number", 2, F.TYPE_DOUBLE),
            _field("flag", 3, F.TYPE_BOOL),
            _field("values", 4, F.TYPE_DOUBLE, repeated=True),
        ],
        "Pose": [
            _field("x", 1, F.TYPE_DOUBLE),
            _field("y", 2, F.TYPE_DOUBLE),
            _field("z", 3, F.TYPE_DOUBLE),
        ],
        "PoseResult": [
            _field("pose", 1, F.TYPE_MESSAGE, type_name=f".{PACKAGE}.Pose"),
            _field("score", 2, F.TYPE_DOUBLE),
            _field("poses", 3, F.TYPE_MESSAGE, repeated=True, type_name=f".{PACKAGE}.Pose"),
            _field("stamp", 4, F.TYPE_MESSAGE, type_name=".google.protobuf.Timestamp"),
        ],
        "EstimatePoseParams": [_field("object", 1, F.TYPE_STRING)],
        "EnableMotionParams": [_field("clear_faults", 1, F.TYPE_BOOL)],
        "MoveParams": [
            _field("target", 1, F.TYPE_MESSAGE, type_name=f".{PACKAGE}.Pose"),
            _field("waypoints", 2, F.TYPE_MESSAGE, repeated=True, type_name=f".{PACKAGE}.Pose"),
            _field("speed", 3, F.TYPE_INT32),
            _field("mode", 4, F.TYPE_ENUM, type_name=f".{PACKAGE}.Mode"),
            _field("label", 5, F.TYPE_MESSAGE, type_name=".google.protobuf.StringValue"),
            _field(
                "tags",
                6,
                F.TYPE_MESSAGE,
                repeated=True,
                type_name=f".{PACKAGE}.MoveParams.TagsEntry",
            ),
            _field("fast", 7, F.TYPE_BOOL),
            _field("slow", 8, F.TYPE_BOOL),
            _field("count", 9, F.TYPE_UINT32),
            _field("wait", 10, F.TYPE_MESSAGE, type_name=".google.protobuf.Duration"),
            _field("data", 11, F.TYPE_MESSAGE, type_name=".google.protobuf.Struct"),
            _field("at", 12, F.TYPE_MESSAGE, type_name=".google.protobuf.Timestamp"),
            _field("any", 13, F.TYPE_MESSAGE, type_name=".google.protobuf.Value"),
        ],
    }
    for name, fields in messages.items():
        message = file.message_type.add(name=name)
        message.field.extend(fields)
    move = next(m for m in file.message_type if m.name == "MoveParams")
    entry = move.nested_type.add(name="TagsEntry")
    entry.field.extend([_field("key", 1, F.TYPE_STRING), _field("value", 2, F.TYPE_STRING)])
    entry.options.map_entry = True
    move.oneof_decl.add(name="pace")
    for field in move.field:
        if field.name in ("fast", "slow"):
            field.oneof_index = 0
    return file


def _proto_of(module_descriptor: object) -> descriptor_pb2.FileDescriptorProto:
    file = descriptor_pb2.FileDescriptorProto()
    module_descriptor.CopyToProto(file)  # type: ignore[attr-defined]
    return file


def file_set() -> descriptor_pb2.FileDescriptorSet:
    return descriptor_pb2.FileDescriptorSet(
        file=[
            _proto_of(timestamp_pb2.DESCRIPTOR),
            _proto_of(wrappers_pb2.DESCRIPTOR),
            _proto_of(duration_pb2.DESCRIPTOR),
            _file(),
        ]
    )


def response() -> skill_pb2.ListSkillsResponse:
    """The skills of examples/skills/basic.py, as far as the unit tests need them."""
    files = file_set()
    struct_files = descriptor_pb2.FileDescriptorSet(file=[_proto_of(struct_pb2.DESCRIPTOR)])
    btexec_files = descriptor_pb2.FileDescriptorSet()
    for module in (executive_pb2.DESCRIPTOR.pool.FindFileByName("btexec/v1/executive.proto"),):
        btexec_files.file.append(_proto_of(module))

    def skill(
        skill_id: str, params: str, result: str, fds: descriptor_pb2.FileDescriptorSet
    ) -> skill_pb2.Skill:
        return skill_pb2.Skill(
            id=skill_id,
            description=f"Test skill {skill_id}.",
            parameter_type=params,
            return_type=result,
            file_descriptor_set=fds,
            server_address="127.0.0.1:1",
        )

    defaults = any_pb2.Any(type_url=f"type.googleapis.com/{PACKAGE}.EchoParams")
    echo = skill("echo", f"{PACKAGE}.EchoParams", f"{PACKAGE}.EchoParams", files)
    echo.default_parameters.CopyFrom(defaults)
    return skill_pb2.ListSkillsResponse(
        skills=[
            echo,
            skill("estimate_pose", f"{PACKAGE}.EstimatePoseParams", f"{PACKAGE}.PoseResult", files),
            skill("enable_motion", f"{PACKAGE}.EnableMotionParams", "", files),
            skill("move", f"{PACKAGE}.MoveParams", "", files),
            skill("dio_read_input", "", "google.protobuf.ListValue", struct_files),
            skill("describe_failure", "", "btexec.v1.NodeFailure", btexec_files),
            skill("vendor.arm.home", "", "", descriptor_pb2.FileDescriptorSet()),
        ]
    )


def catalog() -> Skills:
    return Skills.from_response(response())

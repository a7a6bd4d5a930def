"""The skills catalog: classes from descriptors, checked parameters, assignments, result keys."""

from __future__ import annotations

import inspect
import re
from datetime import UTC, datetime, timedelta

import pytest
from btexec.client import CelExpression
from btexec.client.skills import SkillCall, Skills
from btexec.v1 import skill_pb2
from google.protobuf import descriptor_pool, struct_pb2, wrappers_pb2

from .catalog import PACKAGE, catalog, file_set, response


@pytest.fixture(scope="module")
def skills() -> Skills:
    return catalog()


def test_one_attribute_per_skill_with_completion(skills: Skills) -> None:
    assert skills.ids() == [
        "describe_failure",
        "dio_read_input",
        "echo",
        "enable_motion",
        "estimate_pose",
        "move",
        "vendor.arm.home",
    ]
    names = dir(skills)
    assert {"echo", "estimate_pose", "dio_read_input", "enable_motion"} <= set(names)
    assert issubclass(skills.echo, SkillCall)
    assert skills["echo"] is skills.echo
    assert "echo" in skills and "grasp" not in skills
    assert len(skills) == 7
    # Dotted ids: by package and, when unambiguous, by their last part.
    assert skills.vendor.arm.home is skills["vendor.arm.home"] is skills.home


def test_unknown_skill_names_the_known_ones(skills: Skills) -> None:
    with pytest.raises(AttributeError, match=r"no skill 'grasp'; the executive has: describe_fail"):
        _ = skills.grasp
    with pytest.raises(KeyError, match=r"no skill 'grasp'"):
        _ = skills["grasp"]
    with pytest.raises(AttributeError, match=r"no skill or package vendor.leg"):
        _ = skills.vendor.leg


def test_signature_and_doc_name_parameters_and_types(skills: Skills) -> None:
    signature = inspect.signature(skills.echo)
    assert list(signature.parameters) == ["text", "number", "flag", "values", "return_value_key"]
    assert signature.parameters["values"].annotation == "list of double"
    doc = skills.estimate_pose.__doc__ or ""
    assert "object: string" in doc and f"Returns {PACKAGE}.PoseResult" in doc
    assert "pose: test.skills.v1.Pose" in doc


def test_parameters_are_written_into_the_message(skills: Skills) -> None:
    echo = skills.echo(text="hi", number=2, flag=True, values=[1, 2.5])
    assert echo.parameters.text == "hi"  # type: ignore[attr-defined]
    assert echo.parameters.number == 2.0  # type: ignore[attr-defined]
    assert list(echo.parameters.values) == [1.0, 2.5]  # type: ignore[attr-defined]
    call = echo.proto()
    assert call.skill_id == "echo"
    assert call.parameters.type_url == f"type.googleapis.com/{PACKAGE}.EchoParams"
    assert call.parameters.value == echo.parameters.SerializeToString()
    assert not call.assignments


def test_nested_messages_enums_wrappers_maps(skills: Skills) -> None:
    move = skills.move(
        target={"x": 1, "y": 2.5},
        waypoints=[{"z": 1.0}, {"x": 2.0}],
        mode="MODE_FAST",
        label="left",
        tags={"a": "b"},
        count=7,
    )
    params = move.parameters
    assert (params.target.x, params.target.y) == (1.0, 2.5)  # type: ignore[attr-defined]
    assert [pose.z for pose in params.waypoints] == [1.0, 0.0]  # type: ignore[attr-defined]
    assert params.mode == 1  # type: ignore[attr-defined]
    assert params.label.value == "left"  # type: ignore[attr-defined]
    assert dict(params.tags) == {"a": "b"}  # type: ignore[attr-defined]
    assert skills.move(mode=1).parameters.mode == 1  # type: ignore[attr-defined]
    # A message of the same type, even from another pool (here: the catalog's own class).
    pose_class = skills.registry.message_class(f"{PACKAGE}.Pose")
    assert pose_class is not None
    moved = skills.move(target=pose_class(x=4.0))  # type: ignore[call-arg]
    assert moved.parameters.target.x == 4.0  # type: ignore[attr-defined]


def test_references_become_assignments_with_paths(skills: Skills) -> None:
    estimate = skills.estimate_pose(return_value_key="est")
    provider = skills.dio_read_input(return_value_key="inputs")
    consumer = skills.enable_motion(clear_faults=provider.result[0])
    assert consumer.assignments == {"clear_faults": "inputs[0]"}
    move = skills.move(
        target={"x": estimate.result.pose.x, "y": 1.0},
        waypoints=[{"z": 1.0}, estimate.result.pose, {"y": estimate.result.pose.y}],
        speed=CelExpression("int(est.score * 10.0)"),
    )
    assert move.assignments == {
        "target.x": "est.pose.x",
        "waypoints[1]": "est.pose",
        "waypoints[2].y": "est.pose.y",
        "speed": "int(est.score * 10.0)",
    }
    # Plain values stay; a placeholder keeps each referenced list index present.
    assert move.parameters.target.y == 1.0  # type: ignore[attr-defined]
    assert len(move.parameters.waypoints) == 3  # type: ignore[attr-defined]
    echo = skills.echo(values=[1.0, estimate.result.score])
    assert echo.assignments == {"values[1]": "est.score"}
    assert list(echo.parameters.values) == [1.0, 0.0]  # type: ignore[attr-defined]
    call = move.proto()
    assert [(a.parameter_path, a.cel_expression) for a in call.assignments] == list(
        move.assignments.items()
    )


def test_result_keys_are_generated_unless_named(skills: Skills) -> None:
    first, second = skills.estimate_pose(), skills.estimate_pose()
    pattern = re.compile(r"estimate_pose_[0-9a-f]{32}\Z")
    assert pattern.match(first.return_value_key) and pattern.match(second.return_value_key)
    assert first.return_value_key != second.return_value_key
    assert first.proto().return_value_name == first.return_value_key
    named = skills.estimate_pose(return_value_key="estimate_pose_result")
    assert str(named.result.score) == "estimate_pose_result.score"
    assert re.match(r"vendor_arm_home_[0-9a-f]{32}\Z", skills.home().return_value_key)
    with pytest.raises(ValueError, match=r"return_value_key 'a b' is not usable in CEL"):
        skills.echo(return_value_key="a b")


BAD_PARAMETERS = [
    (
        {"txt": "x"},
        TypeError,
        r"echo: unknown parameter 'txt' \(test.skills.v1.EchoParams has: "
        r"flag, number, text, values\)",
    ),
    ({"number": "2"}, TypeError, r"echo: parameter 'number' expects double, got str '2'"),
    ({"number": True}, TypeError, r"parameter 'number' expects double, got bool"),
    ({"flag": 1}, TypeError, r"parameter 'flag' expects bool, got int 1"),
    ({"text": 3}, TypeError, r"parameter 'text' expects string, got int 3"),
    ({"values": 1.0}, TypeError, r"parameter 'values' expects list of double, got float"),
    ({"values": "abc"}, TypeError, r"parameter 'values' expects list of double, got str"),
    ({"values": [1.0, "x"]}, TypeError, r"parameter 'values\[1\]' expects double, got str"),
]


@pytest.mark.parametrize(("kwargs", "error", "message"), BAD_PARAMETERS)
def test_bad_echo_parameters(
    skills: Skills, kwargs: dict[str, object], error: type[Exception], message: str
) -> None:
    with pytest.raises(error, match=message):
        skills.echo(**kwargs)


BAD_MOVE_PARAMETERS = [
    (
        {"speed": 2**31},
        ValueError,
        r"move: parameter 'speed' expects int32, and 2147483648 is "
        r"outside \[-2147483648, 2147483647\]",
    ),
    ({"count": -1}, ValueError, r"parameter 'count' expects uint32, and -1 is outside"),
    ({"speed": 1.5}, TypeError, r"parameter 'speed' expects int32, got float 1.5"),
    (
        {"mode": "FAST"},
        ValueError,
        r"parameter 'mode' expects enum test.skills.v1.Mode "
        r"\(MODE_UNSPECIFIED, MODE_FAST\), got str 'FAST'",
    ),
    ({"mode": 7}, ValueError, r"parameter 'mode' expects enum"),
    (
        {"target": {"w": 1.0}},
        TypeError,
        r"unknown parameter 'target.w' \(test.skills.v1.Pose "
        r"has: x, y, z\)",
    ),
    ({"target": {"x": "1"}}, TypeError, r"parameter 'target.x' expects double, got str"),
    (
        {"target": 3.0},
        TypeError,
        r"parameter 'target' expects test.skills.v1.Pose \(a message or "
        r"a dict of its fields\), got float",
    ),
    (
        {"target": wrappers_pb2.StringValue(value="x")},
        TypeError,
        r"parameter 'target' expects a test.skills.v1.Pose message, got StringValue",
    ),
    (
        {"waypoints": [{"x": 1.0}, 2]},
        TypeError,
        r"parameter 'waypoints\[1\]' expects "
        r"test.skills.v1.Pose",
    ),
    ({"label": 5}, TypeError, r"parameter 'label' expects string, got int 5"),
    ({"tags": {"a": 1}}, TypeError, r"parameter 'tags\[\"a\"\]' expects string, got int 1"),
    ({"tags": ["a"]}, TypeError, r"parameter 'tags' expects map of string to string"),
    (
        {"fast": True, "slow": False},
        ValueError,
        r"move: parameters 'fast' and 'slow' are both in "
        r"oneof 'pace'; give only one",
    ),
]


@pytest.mark.parametrize(("kwargs", "error", "message"), BAD_MOVE_PARAMETERS)
def test_bad_move_parameters(
    skills: Skills, kwargs: dict[str, object], error: type[Exception], message: str
) -> None:
    with pytest.raises(error, match=message):
        skills.move(**kwargs)


def test_references_are_checked_against_the_parameter_type(skills: Skills) -> None:
    estimate = skills.estimate_pose(return_value_key="est")
    with pytest.raises(
        TypeError,
        match=r"echo: parameter 'number' expects double, but the "
        r"blackboard value est.pose is test.skills.v1.Pose",
    ):
        skills.echo(number=estimate.result.pose)
    with pytest.raises(
        TypeError,
        match=r"parameter 'text' expects string, but the blackboard "
        r"value est.score is double",
    ):
        skills.echo(text=estimate.result.score)
    with pytest.raises(TypeError, match=r"parameter 'values' expects list of double, but"):
        skills.echo(values=estimate.result.score)
    with pytest.raises(TypeError, match=r"parameter 'target' expects test.skills.v1.Pose, but"):
        skills.move(target=estimate.result.poses)
    with pytest.raises(ValueError, match=r"parameter 'tags' is a map field"):
        skills.move(tags=estimate.result.pose)
    # Compatible or unknown types pass: numbers convert, dynamic values are the executive's.
    skills.move(speed=estimate.result.score, target=estimate.result.poses[0])
    skills.enable_motion(clear_faults=skills.dio_read_input().result[3])


def test_positional_parameters_are_refused(skills: Skills) -> None:
    with pytest.raises(TypeError, match=r"echo takes keyword parameters only"):
        skills.echo("hi")
    with pytest.raises(TypeError, match=r"built by a skills catalog"):
        SkillCall()


def test_defaults_come_from_the_skill(skills: Skills) -> None:
    listed = response()
    echo = next(skill for skill in listed.skills if skill.id == "echo")
    defaults = skills.echo.info.parameter_class(number=2.5, text="default")
    echo.default_parameters.value = defaults.SerializeToString()
    with_defaults = Skills.from_response(listed)
    assert with_defaults.echo().parameters.number == 2.5  # type: ignore[attr-defined]
    assert with_defaults.echo(number=1).parameters.number == 1.0  # type: ignore[attr-defined]
    assert with_defaults.echo(number=1).parameters.text == "default"  # type: ignore[attr-defined]
    echo.default_parameters.type_url = "type.googleapis.com/test.skills.v1.Pose"
    with pytest.raises(AttributeError, match=r"its default parameters are a test.skills.v1.Pose"):
        _ = Skills.from_response(listed).echo


def test_messages_live_in_a_private_pool(skills: Skills) -> None:
    with pytest.raises(KeyError):
        descriptor_pool.Default().FindMessageTypeByName(f"{PACKAGE}.EchoParams")
    assert skills.registry.find_descriptor(f"{PACKAGE}.EchoParams") is not None
    # Two catalogs do not share classes, so two executives cannot collide.
    other = catalog()
    assert other.echo.info.parameter_class is not skills.echo.info.parameter_class
    # Well-known result types keep their helpers.
    result_type = skills.dio_read_input.info.return_type
    assert result_type is not None and result_type.full_name == "google.protobuf.ListValue"
    from google.protobuf import any_pb2

    packed = any_pb2.Any()
    packed.Pack(struct_pb2.ListValue(values=[struct_pb2.Value(bool_value=True)]))
    unpacked = skills.registry.unpack(packed)
    assert isinstance(unpacked, struct_pb2.ListValue) and unpacked.values[0].bool_value
    unknown = any_pb2.Any(type_url="type.googleapis.com/x.Unknown")
    assert skills.registry.unpack(unknown) is unknown  # an unknown type stays an Any


def test_a_skill_with_broken_descriptors_is_reported_not_fatal() -> None:
    broken = skill_pb2.Skill(id="broken", parameter_type=f"{PACKAGE}.Missing")
    broken.file_descriptor_set.CopyFrom(file_set())
    fine = next(skill for skill in response().skills if skill.id == "echo")
    skills = Skills([broken, fine])
    assert skills.echo(text="ok").parameters.text == "ok"  # type: ignore[attr-defined]
    with pytest.raises(
        AttributeError,
        match=r"skill broken cannot be used: skill broken: its "
        r"parameter type test.skills.v1.Missing is not in its file_descriptor_set",
    ):
        _ = skills.broken


def test_a_conflicting_file_version_goes_to_its_own_pool() -> None:
    first = next(skill for skill in response().skills if skill.id == "echo")
    second = skill_pb2.Skill()
    second.CopyFrom(first)
    second.id = "echo2"
    file = next(f for f in second.file_descriptor_set.file if f.name.startswith("test/"))
    echo_params = next(m for m in file.message_type if m.name == "EchoParams")
    echo_params.field.add(name="extra", number=9, type=9, label=1)
    skills = Skills([first, second])
    assert "extra" not in skills.echo.parameter_names()
    assert "extra" in skills.echo2.parameter_names()
    assert skills.echo2(extra="x").parameters.extra == "x"  # type: ignore[attr-defined]


def test_well_known_parameter_types_take_python_values(skills: Skills) -> None:
    move = skills.move(
        wait=timedelta(milliseconds=1500),
        data={"a": [1, "x"], "b": None},
        at=datetime(2024, 1, 2, tzinfo=UTC),
        any={"k": True},
    )
    params = move.parameters
    assert params.wait.ToTimedelta() == timedelta(seconds=1.5)  # type: ignore[attr-defined]
    assert params.data["a"][1] == "x"  # type: ignore[attr-defined]
    assert params.at.seconds == 1704153600  # type: ignore[attr-defined]
    assert params.any.struct_value["k"] is True  # type: ignore[attr-defined]
    assert skills.move(wait=2).parameters.wait.seconds == 2  # type: ignore[attr-defined]
    with pytest.raises(TypeError, match=r"parameter 'data' \(google.protobuf.Struct\)"):
        skills.move(data={"a": object()})

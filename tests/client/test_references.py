"""Blackboard references: CEL paths, checks against the result's descriptor, text behaviour."""

from __future__ import annotations

import copy

import pytest
from btexec.client import BT, BlackboardValue, CelExpression
from btexec.client.blackboard_value import shape_of
from btexec.client.skills import Skills
from google.protobuf import wrappers_pb2

from .catalog import catalog


@pytest.fixture(scope="module")
def skills() -> Skills:
    return catalog()


def test_result_attribute_access_builds_the_cel_path(skills: Skills) -> None:
    estimate = skills.estimate_pose(object="connector", return_value_key="estimate_pose_result")
    assert str(estimate.result) == "estimate_pose_result"
    assert str(estimate.result.pose.z) == "estimate_pose_result.pose.z"
    assert estimate.result.pose.z.value_access_path() == "estimate_pose_result.pose.z"
    assert str(estimate.result.poses[2].x) == "estimate_pose_result.poses[2].x"
    assert estimate.result.is_toplevel_value
    assert not estimate.result.pose.is_toplevel_value
    assert estimate.result.pose.blackboard_key == "estimate_pose_result"


def test_index_may_be_an_int_a_string_or_another_reference(skills: Skills) -> None:
    provider = skills.dio_read_input(return_value_key="inputs")
    loop = BT.Loop(max_times=3, loop_counter_key="i")
    assert str(provider.result[0]) == "inputs[0]"
    assert str(provider.result[loop.loop_counter]) == "inputs[i]"
    # As in the reference library, a str index into a list is CEL text.
    assert str(provider.result["size(inputs) - 1"]) == "inputs[size(inputs) - 1]"
    estimate = skills.estimate_pose(return_value_key="est")
    assert str(estimate.result.poses[loop.loop_counter].y) == "est.poses[i].y"
    # A str index into a message is a field name (for names a method shadows).
    assert str(estimate.result["score"]) == "est.score"


def test_unknown_field_is_an_attribute_error_listing_the_fields(skills: Skills) -> None:
    estimate = skills.estimate_pose(return_value_key="est")
    with pytest.raises(AttributeError, match=r"est is a test.skills.v1.PoseResult.*'pos'.*"):
        _ = estimate.result.pos
    with pytest.raises(AttributeError, match=r"fields: pose, poses, score, stamp"):
        _ = estimate.result.pos
    with pytest.raises(AttributeError, match=r"est.pose.z is a double; it has no field 'w'"):
        _ = estimate.result.pose.z.w
    with pytest.raises(TypeError, match=r"est.pose is a test.skills.v1.Pose, not a list"):
        _ = estimate.result.pose[0]
    with pytest.raises(TypeError, match=r"est.score is a double; it cannot be indexed"):
        _ = estimate.result.score[0]
    with pytest.raises(TypeError, match=r"an index must be an int, a str or a blackboard"):
        _ = estimate.result.poses[1.5]  # type: ignore[index]


def test_dir_lists_the_fields_for_tab_completion(skills: Skills) -> None:
    estimate = skills.estimate_pose()
    names = dir(estimate.result)
    assert {"pose", "poses", "score", "stamp"} <= set(names)
    assert {"x", "y", "z"} <= set(dir(estimate.result.pose))
    assert {"node_name", "failure_message"} <= set(dir(skills.describe_failure().result))


def test_well_known_types_are_seen_as_cel_sees_them(skills: Skills) -> None:
    inputs = skills.dio_read_input(return_value_key="inputs").result
    assert shape_of(inputs).kind == "list"
    assert shape_of(inputs[0]).kind == "dynamic"
    assert str(inputs[0].anything) == "inputs[0].anything"  # unknown element: no check
    estimate = skills.estimate_pose(return_value_key="est")
    assert shape_of(estimate.result.stamp).describe() == "timestamp"
    with pytest.raises(AttributeError, match=r"est.stamp is a timestamp; it has no field"):
        _ = estimate.result.stamp.seconds
    counter = BT.Retry(retry_counter_key="tries").retry_counter
    assert shape_of(counter).describe() == "int"
    assert counter.value_type is wrappers_pb2.Int64Value.DESCRIPTOR


def test_str_and_f_strings_give_cel_text(skills: Skills) -> None:
    estimate = skills.estimate_pose(return_value_key="estimate_pose_result")
    retry = BT.Retry(max_tries=3, retry_counter_key="retry_counter_x")
    loop = BT.Loop(loop_counter_key="loop_counter_x")
    assert f"{estimate.result.score} > 0.75" == "estimate_pose_result.score > 0.75"
    assert f"{retry.retry_counter} == 0" == "retry_counter_x == 0"
    assert f"{loop.loop_counter:>16}" == "  loop_counter_x"
    assert "size(" + estimate.result.poses + ")" == "size(estimate_pose_result.poses)"
    assert estimate.result.score + " > 1.0" == "estimate_pose_result.score > 1.0"
    condition = BT.Blackboard(f"{estimate.result.score} > 0.75 && {loop.loop_counter} < 3")
    assert condition.proto().blackboard.cel_expression == (
        "estimate_pose_result.score > 0.75 && loop_counter_x < 3"
    )
    flag = skills.echo(return_value_key="e").result.flag
    assert BT.Blackboard(flag).cel_expression == "e.flag"
    inputs = skills.dio_read_input(return_value_key="inputs").result
    assert BT.Blackboard(inputs[0]).cel_expression == "inputs[0]"  # unknown type: allowed
    with pytest.raises(
        TypeError,
        match=r"a condition needs a bool, and estimate_pose_result.pose "
        r"is test.skills.v1.Pose",
    ):
        BT.Blackboard(estimate.result.pose)
    with pytest.raises(TypeError, match=r"estimate_pose_result.score is double"):
        BT.Blackboard(estimate.result.score)


def test_references_are_read_only_and_refuse_truth_and_iteration(skills: Skills) -> None:
    result = skills.estimate_pose(return_value_key="est").result
    with pytest.raises(AttributeError, match=r"read-only"):
        result.score = 3  # type: ignore[misc]
    with pytest.raises(TypeError, match=r"no truth value"):
        bool(result.score)
    with pytest.raises(TypeError, match=r"not a list"):
        list(result.poses)
    assert copy.deepcopy(result) is result
    with pytest.raises(AttributeError):
        _ = result.__wrapped__


def test_references_without_type_allow_any_path() -> None:
    value = BlackboardValue("has_failed")
    assert str(value.inner.deeper[3]["k"]) == "has_failed.inner.deeper[3][k]"
    assert repr(value) == "BlackboardValue('has_failed': a value of unknown type)"


@pytest.mark.parametrize("key", ["", "1abc", "a.b", "with space", "true", "in", "a-b"])
def test_keys_must_be_cel_identifiers(key: str) -> None:
    with pytest.raises(ValueError, match=r"is not usable in CEL"):
        BlackboardValue(key)


def test_cel_expression_holds_text() -> None:
    assert str(CelExpression(BlackboardValue("a").b)) == "a.b"
    assert CelExpression("x + 1") == CelExpression("x + 1")
    with pytest.raises(ValueError, match="must not be empty"):
        CelExpression("  ")
    with pytest.raises(TypeError, match="CEL expression is text"):
        CelExpression(3)  # type: ignore[arg-type]

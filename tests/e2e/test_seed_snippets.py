"""Every code snippet of seeds/behavior_trees.md, run against a real executive and a real
examples/skills/basic.py process.

Each snippet is copied as written (marked ``# seed:``); around it are only the connect
line, the names the snippet assumes (``estimate_connector``, ``node``, ...) and checks
of what the seed says should happen. The seed's last snippet writes
``execution.get_value`` where it means the executive; its indentation, lost in the
page, is restored.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import pytest
from btexec.client import BT, ExecutionFailed, Solution, connect
from btexec.client.skills import SkillCall
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from google.protobuf import struct_pb2

from tests.support.processes import executive_argv, skill_server_argv, started

# basic.py draws estimate_pose's score from a source seeded by the object's name.
HIGH_SCORE_OBJECT = "block"
LOW_SCORE_OBJECT = "connector"


@pytest.fixture(scope="module")
def solution() -> Iterator[Solution]:
    with (
        started(skill_server_argv()) as skill_server,
        started(executive_argv(skill_server.address, extra=["--no-world"])) as executive,
        connect(executive.address) as solution,
    ):
        yield solution


def _wrote(solution: Solution, instance: SkillCall) -> bool:
    """Whether the instance's skill ran in the latest operation (its result key exists)."""
    return solution.executive.is_available(instance.result)


# --- Conditions: subtree conditions -----------------------------------------------------


def test_subtree_condition(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    estimate_connector = BT.Task(
        skills.estimate_pose(object="connector"), name="estimate_connector"
    )

    # seed:
    condition = BT.SubTreeCondition(estimate_connector)

    found, missing = skills.echo(text="found"), skills.echo(text="missing")
    executive.run(BT.Branch(if_condition=condition, then_child=found, else_child=missing))
    assert _wrote(solution, found) and not _wrote(solution, missing)
    assert executive.get_value(found.result.text) == "found"

    # "It will render as False if the skill fails."
    failing_estimate = BT.Task(skills.fail(message="no connector in view"))
    condition = BT.SubTreeCondition(failing_estimate)
    found, missing = skills.echo(text="found"), skills.echo(text="missing")
    executive.run(BT.Branch(if_condition=condition, then_child=found, else_child=missing))
    assert _wrote(solution, missing) and not _wrote(solution, found)


# --- Conditions: blackboard expressions --------------------------------------------------


def test_blackboard_conditions(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive

    # seed:
    condition_always_fail = BT.Blackboard("false")

    gated = BT.Task(skills.echo(text="never"), name="gated").set_decorators(
        BT.Decorators(condition_always_fail)
    )
    with pytest.raises(ExecutionFailed, match=r"node 'gated' .*FAILED_CONDITION") as raised:
        executive.run(gated)
    (node,) = raised.value.operation.update().find_nodes("gated")
    assert node.state == bt_pb2.NODE_STATE_FAILED
    assert node.failure_reason == bt_pb2.FAILURE_REASON_FAILED_CONDITION
    assert not _wrote(solution, gated.action)  # type: ignore[arg-type]

    # seed:
    # Expects a key on the Blackboard called 'has_failed', indicating whether something has failed
    condition_bool = BT.Blackboard("has_failed")

    for has_failed in (True, False):
        recover, carry_on = skills.echo(text="recover"), skills.echo(text="carry on")
        executive.run(
            [
                BT.Data(
                    blackboard_key="has_failed", cel_expression="true" if has_failed else "false"
                ),
                BT.Branch(if_condition=condition_bool, then_child=recover, else_child=carry_on),
            ]
        )
        assert _wrote(solution, recover) is has_failed
        assert _wrote(solution, carry_on) is not has_failed

    # seed:
    # Expects a key on the Blackboard called 'estimate_pose_result' containing a score
    condition_bool = BT.Blackboard("estimate_pose_result.score > 0.75")

    for target, good in ((HIGH_SCORE_OBJECT, True), (LOW_SCORE_OBJECT, False)):
        estimate = skills.estimate_pose(object=target, return_value_key="estimate_pose_result")
        accept, reject = skills.echo(text="accept"), skills.echo(text="reject")
        executive.run(
            [estimate, BT.Branch(if_condition=condition_bool, then_child=accept, else_child=reject)]
        )
        score = executive.get_value(estimate.result.score)
        assert isinstance(score, float)
        assert (score > 0.75) is good, f"basic.py's score for {target!r} moved: {score}"
        assert _wrote(solution, accept) is good and _wrote(solution, reject) is not good


# --- Conditions: compound conditions ------------------------------------------------------


def test_all_of(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    estimate_pose = skills.estimate_pose(object="connector")
    estimate_pose_block = skills.estimate_pose(object="block")

    # seed:
    # Always evaluates to true
    always_true = BT.AllOf(conditions=[])
    # Combine multiple conditions
    condition_all = BT.AllOf(
        conditions=[BT.SubTreeCondition(estimate_pose), BT.SubTreeCondition(estimate_pose_block)]
    )

    for condition, expected in ((always_true, True), (condition_all, True)):
        yes, no = skills.echo(text="yes"), skills.echo(text="no")
        executive.run(BT.Branch(if_condition=condition, then_child=yes, else_child=no))
        assert _wrote(solution, yes) is expected and _wrote(solution, no) is not expected
    # One failing subtree makes all_of false.
    one_fails = BT.AllOf(
        conditions=[BT.SubTreeCondition(estimate_pose), BT.SubTreeCondition(skills.fail())]
    )
    yes, no = skills.echo(text="yes"), skills.echo(text="no")
    executive.run(BT.Branch(if_condition=one_fails, then_child=yes, else_child=no))
    assert _wrote(solution, no) and not _wrote(solution, yes)


def test_any_of(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    estimate_pose_connector = skills.estimate_pose(object="connector")
    estimate_pose_block = skills.estimate_pose(object="block")

    # seed:
    # Always evaluates to false
    always_false = BT.AnyOf(conditions=[])
    # Combine multiple conditions
    condition_any = BT.AnyOf(
        conditions=[
            BT.SubTreeCondition(estimate_pose_connector),
            BT.SubTreeCondition(estimate_pose_block),
        ]
    )

    for condition, expected in ((always_false, False), (condition_any, True)):
        yes, no = skills.echo(text="yes"), skills.echo(text="no")
        executive.run(BT.Branch(if_condition=condition, then_child=yes, else_child=no))
        assert _wrote(solution, yes) is expected and _wrote(solution, no) is not expected
    # any_of stops at the first true condition: the second subtree never runs.
    second = skills.echo(text="second")
    first_true = BT.AnyOf(
        conditions=[BT.SubTreeCondition(estimate_pose_connector), BT.SubTreeCondition(second)]
    )
    yes = skills.echo(text="yes")
    executive.run(BT.Branch(if_condition=first_true, then_child=yes))
    assert _wrote(solution, yes) and not _wrote(solution, second)


def test_not(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    estimate_pose = skills.estimate_pose(object="connector")

    # seed:
    # Enables e.g. failure handling
    negated = BT.Not(condition=BT.SubTreeCondition(tree=estimate_pose))

    yes, no = skills.echo(text="yes"), skills.echo(text="no")
    executive.run(BT.Branch(if_condition=negated, then_child=yes, else_child=no))
    assert _wrote(solution, no) and not _wrote(solution, yes)
    assert _wrote(solution, estimate_pose)  # the condition's subtree ran the skill


# --- Decorators ---------------------------------------------------------------------------


def test_decorators(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    estimate_pose = skills.estimate_pose(object="connector")
    action = skills.echo(text="moved")
    node = BT.Task(action, name="move_to_connector")

    # seed:
    node.set_decorators(BT.Decorators(BT.Not(condition=BT.SubTreeCondition(tree=estimate_pose))))

    # estimate_pose succeeds, so the Not is false: the node fails without running.
    with pytest.raises(ExecutionFailed, match=r"'move_to_connector'.*FAILED_CONDITION"):
        executive.run(node)
    assert not _wrote(solution, action)
    # With a failing subtree the decorator holds and the node runs.
    node.set_decorators(BT.Decorators(BT.Not(condition=BT.SubTreeCondition(tree=skills.fail()))))
    executive.run(node)
    assert executive.get_value(action.result.text) == "moved"


# --- Data flow: return values --------------------------------------------------------------


def test_return_value_as_parameter(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive

    # seed:
    result_provider = skills.dio_read_input()
    result_consumer = skills.enable_motion(clear_faults=result_provider.result[0])

    executive.run([result_provider, result_consumer])

    first_input = executive.get_value(result_provider.result[0])
    assert isinstance(first_input, bool)
    consumed = executive.get_value(result_consumer.result)
    assert consumed.faults_cleared is first_input
    inputs = executive.get_value(result_provider.result)
    assert isinstance(inputs, struct_pb2.ListValue)  # a whole value: its message
    assert inputs.values[0].bool_value is first_input


def test_same_skill_twice_writes_two_keys(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    first, second = skills.estimate_pose(object="connector"), skills.estimate_pose(object="block")
    executive.run([first, second])
    assert first.return_value_key != second.return_value_key
    assert executive.get_value(first.result.object) == "connector"
    assert executive.get_value(second.result.object) == "block"


def test_inspect_values_after_execution(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    estimate_pose = skills.estimate_pose(object="connector")
    # Run in the background, after a short sleep, so await_value really waits.
    operation = executive.run_async([skills.sleep(seconds=0.3), estimate_pose])

    # seed:
    # You can wait for a value to be available before accessing it
    executive.await_value(estimate_pose.result)
    # This will be true because of the use of await_value
    if executive.is_available(estimate_pose.result):
        object_pose_z = executive.get_value(estimate_pose.result.pose.z)

    assert isinstance(object_pose_z, float)
    operation.wait(timeout=30)
    whole = executive.get_value(estimate_pose.result)
    assert whole.pose.z == pytest.approx(object_pose_z)
    assert type(whole).DESCRIPTOR.full_name == "btexec.examples.v1.EstimatePoseResult"


# --- Loop/Retry counters ---------------------------------------------------------------------


def test_loop_and_retry_counters(solution: Solution) -> None:
    skills, executive = solution.skills, solution.executive
    loop_node = BT.Loop()
    loop_node.set_while_condition(BT.Blackboard(f"{loop_node.loop_counter} < 3"))
    seen = skills.echo(number=loop_node.loop_counter)
    loop_node.set_do_child(seen)
    executive.run(loop_node)
    assert executive.get_value(seen.result.number) == 2.0  # 0-based: the third iteration
    assert not executive.is_available(loop_node.loop_counter)  # only while the loop runs

    retry_node = BT.Retry(max_tries=3)
    tried = skills.echo(number=retry_node.retry_counter)
    flaky = skills.fail_n_times(tag=uuid.uuid4().hex, n=2)
    retry_node.set_child(BT.Sequence([tried, flaky]))
    executive.run(retry_node)
    assert executive.get_value(tried.result.number) == 2.0
    assert executive.get_value(flaky.result.attempt) == 3
    assert not executive.is_available(retry_node.retry_counter)

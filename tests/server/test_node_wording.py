"""The wording of the failures node kinds share (issue 14: each said in one place), pinned
where several kinds use it: one run of a Retry's, a Loop's or a for-each Loop's child failing
(nodes/repeats.py repeat_failed), a call's label (nodes/call.py: "[skill echo]"), and a
failing expression (nodes/evaluation.py)."""

from __future__ import annotations

from btexec.v1 import behavior_tree_pb2 as bt

from .conftest import Harness
from .scripted import loop, retry, task, tree

R = bt.FailureReason
JAM = "child 'grab' (id 2) [skill fail] failed: skill 'fail' failed (code 7): jam"


async def test_a_retry_that_runs_out_names_its_tries_and_the_skill_its_child_called(
    harness: Harness,
) -> None:
    grab = task("fail", name="grab", id=2, message="jam")
    op = await harness.run(tree(retry(grab, max_tries=2, id=1)))
    assert op.failure is not None
    assert op.failure.reason == R.FAILURE_REASON_CHILD_FAILED
    assert op.failure.origin_reason == R.FAILURE_REASON_SKILL_ERROR
    assert op.failure.message == f"2 tries failed; {JAM}"


async def test_a_loop_whose_iteration_fails_names_the_iteration(harness: Harness) -> None:
    grab = task("fail", name="grab", id=2, message="jam")
    op = await harness.run(tree(loop(grab, max_times=3, id=1)))
    assert op.failure is not None
    assert op.failure.reason == R.FAILURE_REASON_CHILD_FAILED
    assert op.failure.message == f"iteration 0: {JAM}"


async def test_an_assignment_whose_expression_fails_names_the_field_and_the_expression(
    harness: Harness,
) -> None:
    echo = task("echo", name="say", id=1, assign={"text": "nowhere.text"})
    op = await harness.run(tree(echo))
    assert op.failure is not None
    assert op.failure.reason == R.FAILURE_REASON_EXPRESSION_ERROR
    assert op.failure.origin_name == "say"
    assert op.failure.message.startswith("assignment to 'text' from 'nowhere.text': ")

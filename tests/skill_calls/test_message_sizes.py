"""How calls and outcomes are packed into ExecuteSkillCalls messages (unit tests of the two
packers): everything in one message while it fits, else runs under the size limit (one
larger entry alone), in order, nothing lost or repeated, cancellations in the first."""

from __future__ import annotations

from btexec.server.skill_call_stream import MAX_REQUEST_BYTES, _requests
from btexec.skills.call_stream import MAX_RESPONSE_BYTES, _responses
from btexec.v1 import skill_pb2


def _call(call_id: int, size: int) -> skill_pb2.SkillCall:
    call = skill_pb2.SkillCall(call_id=call_id)
    call.request.skill_id = "echo"
    call.request.parameters.value = b"x" * size
    return call


def _outcome(call_id: int, size: int) -> skill_pb2.SkillCallOutcome:
    outcome = skill_pb2.SkillCallOutcome(call_id=call_id)
    outcome.response.result.value = b"y" * size
    return outcome


def test_calls_that_fit_travel_in_one_message() -> None:
    calls = [_call(i, 100) for i in range(1, 101)]
    [request] = _requests(calls, [7, 8])
    assert list(request.calls) == calls and list(request.cancel) == [7, 8]


def test_calls_past_the_limit_are_split_in_order_under_it() -> None:
    third = MAX_REQUEST_BYTES // 3
    calls = [_call(1, third), _call(2, third), _call(3, third), _call(4, MAX_REQUEST_BYTES + 10)]
    calls += [_call(5, 10)]
    requests = _requests(calls, [9])
    assert [call.call_id for r in requests for call in r.calls] == [1, 2, 3, 4, 5]
    assert [list(r.cancel) for r in requests] == [[9]] + [[]] * (len(requests) - 1)
    assert len(requests) > 1
    for request in requests:
        assert request.ByteSize() <= MAX_REQUEST_BYTES + 100 or len(request.calls) == 1


def test_outcomes_that_fit_travel_in_one_message() -> None:
    outcomes = [_outcome(i, 100) for i in range(1, 101)]
    batch = skill_pb2.ExecuteSkillCallsResponse(outcomes=outcomes)
    assert _responses(batch) == [batch]


def test_outcomes_past_the_limit_are_split_in_order_under_it() -> None:
    half = MAX_RESPONSE_BYTES // 2
    outcomes = [_outcome(1, half), _outcome(2, half), _outcome(3, MAX_RESPONSE_BYTES + 10)]
    outcomes += [_outcome(4, 10), _outcome(5, half)]
    responses = _responses(skill_pb2.ExecuteSkillCallsResponse(outcomes=outcomes))
    assert [o.call_id for r in responses for o in r.outcomes] == [1, 2, 3, 4, 5]
    assert len(responses) > 1
    for response in responses:
        assert response.ByteSize() <= MAX_RESPONSE_BYTES + 100 or len(response.outcomes) == 1

"""A Task timeout longer than any executive accepts is InvalidRequest before sending."""

from __future__ import annotations

from datetime import timedelta

import pytest
from btexec.client.errors import InvalidRequest
from btexec.client.nodes import LONGEST_TIMEOUT_SECONDS, Task
from btexec.v1 import behavior_tree_pb2 as bt_pb2


def test_the_longest_timeout_is_accepted() -> None:
    task = Task(bt_pb2.BehaviorCall(skill_id="noop"), timeout=timedelta(days=30))
    assert task.proto().task.call_behavior.timeout.seconds == LONGEST_TIMEOUT_SECONDS


def test_a_longer_timeout_is_invalid_request_naming_the_limit() -> None:
    limit = r"9000000000\.0 s exceeds the longest timeout, 30 days"
    with pytest.raises(InvalidRequest, match=limit):
        Task(bt_pb2.BehaviorCall(skill_id="noop"), timeout=9e9)

"""Retry backoff: the waits between tries, their defaults, checks, cancel and suspend."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable

import pytest
from btexec.server.nodes import repeats
from btexec.server.nodes.backoff import DEFAULT_UNLIMITED, Backoff
from btexec.server.operations import OperationError
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.protobuf import duration_pb2

from .conftest import Harness, transitions
from .scripted import fail, retry, task, tree

S = bt.NodeState


def _duration(seconds: int = 0, nanos: int = 0) -> duration_pb2.Duration:
    return duration_pb2.Duration(seconds=seconds, nanos=nanos)


def with_backoff(node: bt.Node, **fields: object) -> bt.Node:
    node.retry.backoff.SetInParent()
    for name, value in fields.items():
        if isinstance(value, duration_pb2.Duration):
            getattr(node.retry.backoff, name).CopyFrom(value)
        else:
            setattr(node.retry.backoff, name, value)
    return node


@pytest.fixture
def waits(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    """The waits a Retry asks for, recorded instead of slept (no wall-clock time)."""
    asked: list[float] = []

    async def record(ctx: object, seconds: float) -> None:
        asked.append(seconds)

    monkeypatch.setattr(repeats, "wait", record)
    return asked


async def _until(check: Callable[[], bool], timeout: float = 5.0) -> None:
    async with asyncio.timeout(timeout):
        while not check():
            await asyncio.sleep(0.001)


def test_delays_grow_by_the_multiplier_up_to_the_maximum() -> None:
    delays = Backoff(0.1, 2.0, 1.0).delays()
    assert [round(next(delays), 6) for _ in range(6)] == [0.1, 0.2, 0.4, 0.8, 1.0, 1.0]
    constant = Backoff(0.5).delays()
    assert [next(constant) for _ in range(3)] == [0.5, 0.5, 0.5]
    unbounded = Backoff(1.0, 10.0).delays()
    assert max(next(unbounded) for _ in range(40)) == 315_576_000_000  # the Duration range


async def test_unlimited_retry_without_backoff_waits_the_default(
    harness: Harness, waits: list[float]
) -> None:
    op = await harness.run(tree(retry(task("fail_n_times", tag="u", n=6))))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert Backoff(0.1, 2.0, 10.0) == DEFAULT_UNLIMITED
    assert [round(w, 6) for w in waits] == [0.1, 0.2, 0.4, 0.8, 1.6, 3.2]


async def test_limited_retry_without_backoff_tries_again_at_once(
    harness: Harness, waits: list[float]
) -> None:
    op = await harness.run(tree(retry(task("fail_n_times", tag="l", n=2), max_tries=3)))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert waits == []


async def test_a_given_backoff_applies_to_a_limited_retry(
    harness: Harness, waits: list[float]
) -> None:
    node = with_backoff(
        retry(task("fail_n_times", tag="g", n=5), max_tries=4),
        initial_delay=_duration(1),
        multiplier=3.0,
        max_delay=_duration(5),
    )
    op = await harness.run(tree(node))
    assert op.state == ex.OPERATION_STATE_FAILED
    assert waits == [1.0, 3.0, 5.0]  # no wait after the last try


async def test_an_empty_backoff_retries_back_to_back(harness: Harness, waits: list[float]) -> None:
    op = await harness.run(tree(with_backoff(retry(task("fail_n_times", tag="e", n=3)))))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert waits == []


async def test_unset_multiplier_means_a_constant_wait(harness: Harness, waits: list[float]) -> None:
    node = with_backoff(retry(task("fail_n_times", tag="c", n=3)), initial_delay=_duration(0, 5))
    op = await harness.run(tree(node))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert waits == [5e-9, 5e-9, 5e-9]


@pytest.mark.parametrize(
    ("fields", "path", "says"),
    [
        ({"initial_delay": _duration(-1)}, "initial_delay", "negative"),
        ({"initial_delay": _duration(0, -5)}, "initial_delay", "negative"),
        ({"initial_delay": _duration(0, 1_000_000_000)}, "initial_delay", "Duration range"),
        ({"initial_delay": _duration(315_576_000_001)}, "initial_delay", "Duration range"),
        ({"initial_delay": _duration(1), "multiplier": 0.5}, "multiplier", "at least 1"),
        ({"initial_delay": _duration(1), "multiplier": -2.0}, "multiplier", "at least 1"),
        ({"initial_delay": _duration(1), "multiplier": math.nan}, "multiplier", "finite"),
        ({"initial_delay": _duration(1), "multiplier": math.inf}, "multiplier", "finite"),
        ({"initial_delay": _duration(2), "max_delay": _duration(1)}, "max_delay", "shorter"),
        ({"max_delay": _duration(-3)}, "max_delay", "negative"),
    ],
)
def test_a_bad_backoff_is_refused_naming_its_path(
    harness: Harness, fields: dict[str, object], path: str, says: str
) -> None:
    node = with_backoff(retry(fail("x")), **fields)
    with pytest.raises(OperationError) as raised:
        harness.manager.create(tree(node))
    assert raised.value.kind.value == "invalid"
    assert raised.value.message.startswith(f"root.retry.backoff.{path}: ")
    assert says in raised.value.message


async def test_cancel_ends_a_long_wait_at_once(harness: Harness) -> None:
    node = with_backoff(retry(fail("down", name="try")), initial_delay=_duration(3600))
    op = harness.manager.create(tree(node))
    harness.manager.start(op.id)
    await _until(lambda: S.NODE_STATE_FAILED in transitions(op, "try"))
    harness.manager.cancel(op.id)
    await asyncio.wait_for(op.done.wait(), 1.0)
    assert op.state == ex.OPERATION_STATE_CANCELED
    assert transitions(op, "try").count(S.NODE_STATE_FAILED) == 1


async def test_suspend_takes_effect_during_a_long_wait_which_goes_on_after_resume(
    harness: Harness,
) -> None:
    node = with_backoff(retry(fail("down", name="try")), initial_delay=_duration(3600))
    op = harness.manager.create(tree(node))
    harness.manager.start(op.id)
    await _until(lambda: S.NODE_STATE_FAILED in transitions(op, "try"))
    harness.manager.suspend(op.id)
    await _until(lambda: op.state == ex.OPERATION_STATE_SUSPENDED, timeout=1.0)
    harness.manager.resume(op.id)
    await _until(lambda: op.state == ex.OPERATION_STATE_RUNNING, timeout=1.0)
    assert transitions(op, "try").count(S.NODE_STATE_SELECTED) == 1  # still waiting
    harness.manager.cancel(op.id)
    await asyncio.wait_for(op.done.wait(), 1.0)
    assert op.state == ex.OPERATION_STATE_CANCELED

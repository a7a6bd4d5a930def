"""SharedAnswers (web/shared_answers.py), what the fleet page's snapshots and health checks
share: callers asking at once share one make, a fresh answer is kept, a failure is not
(unit tests: the make is a coroutine the test releases, no clock)."""

from __future__ import annotations

import asyncio

import pytest
from btexec.server.web.shared_answers import SharedAnswers


async def test_callers_at_once_share_one_make_per_key() -> None:
    release = asyncio.Event()
    made: list[str] = []

    async def make(key: str) -> str:
        made.append(key)
        await release.wait()
        return key.upper()

    answers = SharedAnswers(make, every=3600.0)
    waiting = [asyncio.ensure_future(answers.get(k)) for k in ("a", "a", "b", "a")]
    await asyncio.sleep(0)  # let every caller reach the make it waits for
    release.set()
    assert await asyncio.gather(*waiting) == ["A", "A", "B", "A"]
    assert sorted(made) == ["a", "b"]
    assert await answers.get("a") == "A" and made.count("a") == 1  # kept while fresh


async def test_an_answer_past_every_is_made_again() -> None:
    made: list[int] = []

    async def make(key: int) -> int:
        made.append(key)
        return len(made)

    answers = SharedAnswers(make, every=0.0)  # never fresh
    assert [await answers.get(7), await answers.get(7)] == [1, 2]


async def test_a_failed_make_reaches_every_waiting_caller_and_is_not_kept() -> None:
    release = asyncio.Event()
    calls = 0

    async def make(key: str) -> str:
        nonlocal calls
        calls += 1
        await release.wait()
        if calls == 1:
            raise RuntimeError("record unreachable")
        return "ok"

    answers = SharedAnswers(make, every=3600.0)
    waiting = [asyncio.ensure_future(answers.get("k")) for _ in range(3)]
    await asyncio.sleep(0)
    release.set()
    for outcome in await asyncio.gather(*waiting, return_exceptions=True):
        assert isinstance(outcome, RuntimeError)
    assert await answers.get("k") == "ok" and calls == 2


async def test_a_caller_that_leaves_does_not_cancel_the_make_for_the_others() -> None:
    release = asyncio.Event()

    async def make(key: str) -> str:
        await release.wait()
        return "done"

    answers = SharedAnswers(make, every=3600.0)
    leaving = asyncio.ensure_future(answers.get("k"))
    staying = asyncio.ensure_future(answers.get("k"))
    await asyncio.sleep(0)
    leaving.cancel()
    with pytest.raises(asyncio.CancelledError):
        await leaving
    release.set()
    assert await staying == "done"

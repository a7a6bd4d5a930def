"""The CEL cost model: the compile-time estimate, the run-time meter, slices and their limits."""

from __future__ import annotations

import asyncio
import gc
import time
from collections.abc import Iterator, Mapping
from typing import Any

import celpy
import pytest
from btexec.server.cel import (
    INLINE_COST,
    CelCostError,
    CelCostEstimateError,
    CelEvaluationError,
    compile_expression,
)
from btexec.server.cel.cost import Meter, number
from btexec.server.cel.pacing import collector_paused
from btexec.server.cel.parsing import _environment, _parse
from btexec.server.cel.slicing import sliced
from celpy import celtypes as ct


def literal(n: int) -> str:
    return "[" + ",".join(["1"] * n) + "]"


def ints(n: int) -> ct.ListType:
    return ct.ListType([ct.IntType(1) for _ in range(n)])


def nested(n: int) -> str:
    lst = literal(n)
    return f"k == 1 && {lst}.map(x, {lst}.map(y, {lst} + {lst})).size() > 0"


# ---------------------------------------------------------------- the compile-time estimate


def test_the_issue_expression_is_refused_naming_the_limit() -> None:
    with pytest.raises(CelCostEstimateError) as caught:
        compile_expression(nested(200))
    message = caught.value.message
    assert message.startswith("CEL cost estimate ")
    assert message.endswith("exceeds the limit 1e6 (cel max cost)")
    assert caught.value.estimate > 1e7 and caught.value.limit == 1_000_000


def test_nesting_multiplies_the_estimate() -> None:
    one = compile_expression(f"{literal(50)}.map(x, x).size() > 0").cost_estimate
    two = compile_expression(f"{literal(50)}.map(x, {literal(50)}.map(y, y)).size() > 0")
    assert 40 * one < two.cost_estimate < 200 * one


def test_concatenation_costs_the_size_it_builds() -> None:
    short = compile_expression("'a' + 'b'").cost_estimate
    text = "'" + "a" * 800 + "'"
    long = compile_expression(f"{text} + {text}").cost_estimate
    assert long - short >= 2 * 800 // 8  # 8 characters a unit
    lists = compile_expression(f"{literal(100)} + {literal(100)}").cost_estimate
    assert lists > 2 * 100 + 200  # building both literals, then copying both


@pytest.mark.parametrize(
    "text",
    [
        f"{literal(40)}.reduce(r, i, 'ab', r + r).size() > 0",  # doubles 40 times
        f"{literal(40)}.reduce(r, i, s, r + r).size() > 0",  # even from a blackboard value
        "L.all(a, L.all(b, L.all(c, L.all(d, a == d))))".replace("L", literal(40)),
        f"{literal(1000)}.all(x, {literal(1000)}.exists(y, y != x))",
    ],
)
def test_hostile_literals_are_refused(text: str) -> None:
    with pytest.raises(CelCostEstimateError, match=r"\(cel max cost\)"):
        compile_expression(text)


def test_blackboard_sizes_are_unknown_at_compile_time() -> None:
    # Counted as one element each: accepted, and left to the meter.
    expression = compile_expression("big.map(x, big.map(y, big + big)).size() > 0")
    assert expression.cost_estimate < 100


def test_max_cost_can_be_given_and_an_estimate_under_it_compiles() -> None:
    text = f"{literal(100)}.map(x, {literal(100)}.map(y, y)).size() > 0"
    compile_expression(text)
    with pytest.raises(CelCostEstimateError, match="exceeds the limit 20000 "):
        compile_expression(text, max_cost=20_000)


@pytest.mark.parametrize(
    ("value", "text"),
    [(20_000, "20000"), (1e6, "1e6"), (3.2e9, "3.2e9"), (1_050_000, "1.05e6"), (6.46e7, "6.46e7")],
)
def test_numbers_read_as_a_person_writes_them(value: float, text: str) -> None:
    assert number(value) == text


# ---------------------------------------------------------------------- the run-time meter


def test_the_meter_charges_what_concatenation_builds() -> None:
    expression = compile_expression("a + a")
    small, large = Meter(10**9, "test"), Meter(10**9, "test")
    expression.runner.evaluate({"a": ints(10)}, small)  # type: ignore[attr-defined]
    expression.runner.evaluate({"a": ints(1000)}, large)  # type: ignore[attr-defined]
    assert large.spent - small.spent == 2 * (1000 - 10)
    text_meter = Meter(10**9, "test")
    expression.runner.evaluate({"a": ct.StringType("x" * 8000)}, text_meter)  # type: ignore[attr-defined]
    assert text_meter.spent >= 2 * 1000


def test_comparisons_pay_for_what_they_traverse() -> None:
    expression = compile_expression("a == a && 1 in a")
    meter = Meter(10**9, "test")
    expression.runner.evaluate({"a": ints(5000)}, meter)  # type: ignore[attr-defined]
    assert meter.spent > 2 * 5000


def test_a_synchronous_evaluation_stops_at_the_inline_cost() -> None:
    expression = compile_expression("big.map(x, big.map(y, y)).size()")
    with pytest.raises(CelCostError) as caught:
        expression.evaluate({"big": ints(100)})
    assert caught.value.limit == "cel inline cost"
    assert caught.value.message == (
        f"CEL evaluation cost exceeds the limit {INLINE_COST} (cel inline cost)"
    )
    assert expression.evaluate({"big": ints(100)}, max_cost=10**6) == 100


async def test_an_async_evaluation_continues_in_slices_up_to_the_max_cost() -> None:
    expression = compile_expression("big.map(x, big.filter(y, y == x).size()).size()")
    assert await expression.evaluate_async({"big": ints(150)}) == 150  # 22,500 steps
    hostile = compile_expression("big.map(x, big.map(y, big + big)).size() > 0")
    with pytest.raises(CelCostError) as caught:
        await hostile.evaluate_bool_async({"big": ints(200)})
    assert caught.value.message == "CEL evaluation cost exceeds the limit 1e6 (cel max cost)"


async def test_the_cost_error_is_not_absorbed_by_or() -> None:
    hostile = compile_expression("big.map(x, big.map(y, big + big)).size() > 0 || true")
    with pytest.raises(CelCostError):
        await hostile.evaluate_async({"big": ints(200)})


def test_a_deadline_stops_a_paced_meter() -> None:
    expression = compile_expression("big.all(x, x == 1)")
    meter = Meter(10**9, "cel max cost", deadline=time.monotonic() - 1, paced=True)
    with pytest.raises(CelCostError, match=r"\(cel evaluation deadline\)"):
        expression.runner.evaluate({"big": ints(5000)}, meter)  # type: ignore[attr-defined]


@pytest.mark.parametrize("text", ["'ab' * 3", "[1] * 3", "'a%s' % 'b'", "'%s' % [1]", "b'a' * 2"])
def test_strings_and_lists_are_not_repeated_or_formatted(text: str) -> None:
    with pytest.raises(CelEvaluationError, match="no such overload"):
        compile_expression(text).evaluate({})


class Counting(Mapping[str, Any]):
    def __init__(self, values: dict[str, Any]) -> None:
        self.data = values
        self.reads: list[str] = []

    def __getitem__(self, key: str) -> Any:
        self.reads.append(key)
        return self.data[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self.data)

    def __len__(self) -> int:
        return len(self.data)


async def test_a_sliced_evaluation_reads_a_snapshot_of_the_names_it_uses() -> None:
    board = Counting({"big": ints(150), "other": ct.IntType(1)})
    expression = compile_expression("big.map(x, big.filter(y, y == x).size()).size()")
    task = asyncio.create_task(expression.evaluate_async(board))
    await asyncio.sleep(0)  # it is sliced now: the blackboard changes meanwhile
    board.data["big"] = ints(3)
    assert await task == 150
    assert "other" not in board.reads


# --------------------------------------------------------------------------------- slices


async def test_the_loop_runs_between_slices() -> None:
    ticks = 0

    async def ticker() -> None:
        nonlocal ticks
        while True:
            ticks += 1
            await asyncio.sleep(0)

    running = asyncio.create_task(ticker())
    expression = compile_expression("big.map(x, big.filter(y, y == x).size()).size()")
    await expression.evaluate_async({"big": ints(150)})  # ~0.1-0.5 s of work
    running.cancel()
    assert ticks > 5


async def test_a_cancelled_sliced_evaluation_is_abandoned() -> None:
    expression = compile_expression("big.map(x, big.filter(y, y == x).size()).size()")
    task = asyncio.create_task(expression.evaluate_async({"big": ints(300)}))
    await asyncio.sleep(0)
    await asyncio.sleep(0)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert gc.isenabled()
    # The loop's own evaluations are metered as before.
    with pytest.raises(CelCostError, match="cel inline cost"):
        expression.evaluate({"big": ints(300)})


async def test_a_sliced_compile_gives_the_same_expression() -> None:
    text = f"k == 1 && {literal(100)}.exists(x, x == k)"
    expression = await sliced(compile_expression, text)
    assert expression.evaluate_bool({"k": ct.IntType(1)}) is True
    with pytest.raises(CelCostEstimateError):
        await sliced(compile_expression, nested(200))


def test_token_by_token_parsing_builds_celpy_s_tree() -> None:
    environment = _environment(None)
    for text in ["a.b > 1 && c[2] in [1, 2]", "x.map(i, i * 2)", "'s\\n' + b'x' != ''"]:
        assert _parse(environment, text) == celpy.Environment().compile(text)


def test_the_collector_waits_while_cel_works_and_comes_back() -> None:
    assert gc.isenabled()
    with collector_paused():
        with collector_paused():
            assert not gc.isenabled()
        assert not gc.isenabled()
    assert gc.isenabled()

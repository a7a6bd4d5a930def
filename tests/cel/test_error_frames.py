"""A CEL error (and a refused tree's) leaves the engine without the frames it was raised through.

Those frames hold a refused compile's parse tree (1,600 lark Trees for the expression below;
13,000 for the nine refusals of test_hostile_cel), a refused tree's half-compiled nodes
(34,000 objects for 300 nodes) and a failed evaluation's scopes and values. Kept by the error,
they were freed only by the cyclic collector once gRPC's abort put the error in a reference
cycle, and that one collection held the executive's loop 70-280 ms (test_hostile_cel's loop
hold). Here: while the caller still holds the error, none of that is alive (counted with the
collector off, so only reference counting frees anything) and no evaluator frame is in the
error's traceback.
"""

from __future__ import annotations

import asyncio
import gc
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import lark
import pytest
from btexec.server.cel import CelCostError, CelError, compile_expression
from btexec.server.operations import OperationError, OperationManager
from btexec.server.store.memory import MemoryStore
from btexec.v1 import behavior_tree_pb2 as bt
from celpy import celtypes

from tests.integration.trees import Counter, seq, tree
from tests.server.scripted import ScriptedSkills, resolve


def literal(n: int) -> str:
    return "[" + ",".join(["1"] * n) + "]"


NESTED = f"k == 1 && {literal(200)}.map(x, {literal(200)}.map(y, {literal(200)} + {literal(200)}))"
COSTLY = "big.map(x, big.map(y, big + big)).size() > 0"  # over the limit only through 'big'


def alive(kind: type) -> int:
    return sum(1 for thing in gc.get_objects() if isinstance(thing, kind))


@contextmanager
def collector_off() -> Iterator[None]:
    enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def held_while_caught(kind: type, failing: Callable[[], Any]) -> tuple[CelError, int]:
    """The error `failing` raises, and how many more `kind` objects are alive while it is held."""
    compile_expression("k == [1, 2]")  # the parser's own grammar trees are built once, here
    with collector_off():
        before = alive(kind)
        with pytest.raises(CelError) as info:
            failing()
        return info.value, alive(kind) - before


def test_a_refused_compile_does_not_keep_its_parse_tree() -> None:
    error, trees = held_while_caught(lark.Tree, lambda: compile_expression(NESTED))
    assert "(cel max cost)" in str(error)
    assert trees < 50, f"{trees} parse-tree nodes alive through the error's frames"


def test_a_syntax_error_does_not_keep_its_parse_state() -> None:
    error, trees = held_while_caught(lark.Tree, lambda: compile_expression(NESTED + " &&"))
    assert "syntax error" in str(error)
    assert trees < 50, trees


def big() -> dict[str, Any]:
    return {"big": celtypes.ListType([celtypes.IntType(1)] * 200)}


def frames(error: BaseException | None) -> Iterator[str]:
    """The code files of every frame `error` (and the errors behind it) still holds."""
    while error is not None:
        trace = error.__traceback__
        while trace is not None:
            yield trace.tb_frame.f_code.co_filename
            trace = trace.tb_next
        error = error.__cause__ or error.__context__


def evaluator_frames(error: BaseException) -> list[str]:
    return [name for name in frames(error) if "celpy" in name or name.endswith("evaluator.py")]


def test_an_evaluation_over_the_limit_keeps_none_of_the_evaluators_frames() -> None:
    expression = compile_expression(COSTLY)
    variables = big()
    with pytest.raises(CelCostError) as info:
        expression.evaluate(variables, max_cost=1_000_000)
    assert evaluator_frames(info.value) == []


def test_a_sliced_evaluation_over_the_limit_keeps_none_of_the_evaluators_frames() -> None:
    expression = compile_expression(COSTLY)
    variables = big()
    with pytest.raises(CelCostError) as info:
        asyncio.run(expression.evaluate_async(variables))
    assert evaluator_frames(info.value) == []


def test_an_evaluation_error_keeps_none_of_the_evaluators_frames() -> None:
    with pytest.raises(CelError) as info:
        compile_expression("big[0] / (big[1] - 1) > 0").evaluate(big())
    assert "division by zero" in str(info.value)
    assert evaluator_frames(info.value) == []


def test_a_refused_tree_does_not_keep_its_half_compiled_nodes() -> None:
    """CreateOperation's path: 300 compiled nodes before the one that is refused."""
    ids = Counter()
    nodes = [_data(ids, f"[1, 2, 3].map(x, x * 2).size() + {i}") for i in range(300)]
    request = tree(seq(ids, *nodes, _data(ids, "1 +")))
    compile_expression("k == [1, 2]")

    async def refused() -> tuple[OperationError, int]:
        manager = OperationManager(ScriptedSkills(), resolve, MemoryStore())  # type: ignore[arg-type]
        try:
            with collector_off():
                before = len(gc.get_objects())
                with pytest.raises(OperationError) as info:
                    manager.compile(request)
                return info.value, len(gc.get_objects()) - before
        finally:
            await manager.close()

    error, grown = asyncio.run(refused())
    assert "children[300]" in error.message
    assert grown < 1000, f"{grown} objects alive through the error's frames"


def _data(ids: Counter, expression: str) -> bt.Node:
    write = bt.DataNode.CreateOrUpdate(blackboard_key="a", cel_expression=expression)
    return bt.Node(id=ids(), data=bt.DataNode(create_or_update=write))

"""For-each Loops (LoopNode.for_each) in the interpreter: items unpacked into the value
key, the counter is the index, empty lists, reruns see new data, failures, bad input."""

from __future__ import annotations

from typing import Any

import pytest
from btexec.server.compiler import TreeError, compile_tree
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.protobuf import any_pb2

from tests.server.conftest import Harness
from tests.server.scripted import (
    Params,
    ScriptedSkills,
    data_cel,
    data_proto,
    fallback,
    node,
    resolve,
    seq,
    task,
    tree,
)

R = bt.FailureReason


def for_each(
    do: bt.Node,
    generator: str = "",
    protos: list[Any] | None = None,
    value_key: str = "item",
    counter: str = "i",
    **kw: Any,
) -> bt.Node:
    lp = bt.LoopNode(loop_counter_key=counter)
    lp.do.CopyFrom(do)
    lp.for_each.value_blackboard_key = value_key
    if protos is not None:
        for message in protos:
            packed = any_pb2.Any()
            packed.Pack(message)
            lp.for_each.protos.items.append(packed)
    else:
        lp.for_each.generator_cel_expression = generator
    return node(loop=lp, **kw)


def record(**assign: str) -> bt.Node:
    """An echo Task whose parameters show what the body saw."""
    return task("echo", assign=dict(assign), name="body")


def cubes() -> bt.Node:
    return seq(
        *(data_proto(k, Params(text=k, number=n)) for k, n in [("a", 1), ("b", 2), ("c", 3)])
    )


async def test_items_are_unpacked_and_counter_is_index(harness: Harness) -> None:
    body = record(text="item.text", number="item.number", i="i")
    op = await harness.run(tree(seq(cubes(), for_each(body, "[a, b, c]"))))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    seen = [(p["text"], p["number"], p["i"]) for p in harness.skills.called("echo")]
    assert seen == [("a", 1.0, 0), ("b", 2.0, 1), ("c", 3.0, 2)]
    assert "item" not in op.blackboard and "i" not in op.blackboard


async def test_cel_values_and_list_of_protos(harness: Harness) -> None:
    op = await harness.run(tree(for_each(record(number="item * 2.0"), "[1.0, 2.5]")))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert [p["number"] for p in harness.skills.called("echo")] == [2.0, 5.0]
    harness.skills.calls.clear()
    op = await harness.run(
        tree(for_each(record(text="item.text"), protos=[Params(text="x"), Params(text="y")]))
    )
    assert [p["text"] for p in harness.skills.called("echo")] == ["x", "y"]


async def test_empty_list_runs_nothing_and_succeeds(harness: Harness) -> None:
    op = await harness.run(tree(for_each(record(text="item"), "[]")))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert harness.skills.called("echo") == []


async def test_generator_is_evaluated_at_each_start(harness: Harness) -> None:
    """An outer Loop changes the list between two starts of the inner one."""
    inner = for_each(record(text="item"), "lists[o]", value_key="item", counter="i")
    outer = bt.LoopNode(max_times=2, loop_counter_key="o")
    outer.do.CopyFrom(inner)
    root = seq(data_cel("lists", "[['p', 'q'], ['r']]"), node(loop=outer))
    op = await harness.run(tree(root))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert [p["text"] for p in harness.skills.called("echo")] == ["p", "q", "r"]


async def test_failing_second_item_fails_the_loop_unless_handled(harness: Harness) -> None:
    body = seq(data_cel("check", "item.number < 2.0 ? 1 : missing"), record(text="item.text"))
    op = await harness.run(tree(seq(cubes(), for_each(body, "[a, b, c]", name="each"))))
    assert op.state == ex.OPERATION_STATE_FAILED
    loop = next(n for n in op.compiled.nodes() if n.name == "each")
    assert loop.failure_message.startswith("item 1: ")
    assert [p["text"] for p in harness.skills.called("echo")] == ["a"]
    harness.skills.calls.clear()
    handled = fallback((None, body), (None, data_cel("skipped", "item.text")))
    op = await harness.run(tree(seq(cubes(), for_each(handled, "[a, b, c]"))))
    assert op.state == ex.OPERATION_STATE_SUCCEEDED
    assert [p["text"] for p in harness.skills.called("echo")] == ["a"]


async def test_non_list_at_run_time_fails_naming_the_generator(harness: Harness) -> None:
    op = await harness.run(
        tree(seq(data_cel("m", "{'a': 1}"), for_each(record(), "m", name="each")))
    )
    loop = next(n for n in op.compiled.nodes() if n.name == "each")
    assert loop.failure_reason == R.FAILURE_REASON_EXPRESSION_ERROR
    assert loop.failure_message == "for_each generator 'm' is map, not a list"


@pytest.mark.parametrize(
    ("mutate", "where"),
    [
        (
            lambda lp: setattr(lp, "max_times", 3),
            "root.loop.max_times: cannot be combined with for_each (use a while condition over "
            "the counter)",
        ),
        (
            lambda lp: getattr(lp, "while").blackboard.SetInParent(),
            "root.loop.while: cannot be combined with for_each",
        ),
        (
            lambda lp: setattr(lp.for_each, "value_blackboard_key", ""),
            "root.loop.for_each.value_blackboard_key: missing",
        ),
        (
            lambda lp: setattr(lp.for_each, "generator_cel_expression", "42"),
            "root.loop.for_each.generator_cel_expression: generator '42' is int, not a list",
        ),
        (
            lambda lp: setattr(lp.for_each, "generator_cel_expression", "[1,"),
            "root.loop.for_each.generator_cel_expression: CEL does not compile",
        ),
    ],
)
def test_bad_for_each_is_refused_at_compile_time(mutate: Any, where: str) -> None:
    root = for_each(record(), "[1]")
    mutate(root.loop)
    with pytest.raises(TreeError) as error:
        compile_tree(tree(root), ScriptedSkills(), resolve)  # type: ignore[arg-type]
    assert str(error.value).startswith(where)

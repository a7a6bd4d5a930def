"""Multi-megabyte blackboard values: written, read by CEL and returned, the loop unblocked.

A 3.8 MB ListValue (350,000 numbers) used to hold the executive's loop 276-296 ms on its
first CEL read (the protobuf -> CEL conversion ran in one go) and 35-38 ms in UpdateValue
(the value's parse); its cached CEL form (350,000 GC-tracked objects) then made every full
collection take 130-140 ms. Now the parse and the conversion run in slices
(cel_values.merge_in_pieces, cel_values' pacing, blackboard.SLICE_BYTES) and a value that
big is not kept in CEL form (blackboard.CACHE_MAX_BYTES). Here it goes through UpdateValue,
Evaluate, a condition and a Data node of a running tree and GetValue, with the results
checked and each step's loop hold within DESIGN §10's 50 ms (the figures are printed).
"""

from __future__ import annotations

import asyncio
import gc

import grpc
import pytest
from btexec.server import cel_values
from btexec.server.blackboard import CACHE_MAX_BYTES, Blackboard
from btexec.server.cel import CelCostError, compile_expression
from btexec.server.tree_scope import ScopedBlackboard
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import blackboard_pb2 as bb
from google.protobuf import any_pb2, struct_pb2, wrappers_pb2

from tests.debugging.session import Session
from tests.support.loop_lag import LOOP_LAG_LIMIT, LoopFigures, loop_figures_sync

from .conftest import Cell
from .trees import Counter, cel, seq, task, tree

N = 350_000
LAST = (N - 1) * 0.5


def big_list() -> struct_pb2.ListValue:
    """N numbers, 0.0, 0.5, 1.0 ...: 3.85 MB serialized."""
    value = struct_pb2.ListValue()
    value.extend([i * 0.5 for i in range(N)])
    return value


def packed(message: struct_pb2.ListValue) -> any_pb2.Any:
    value = any_pb2.Any()
    value.Pack(message)
    return value


# Expression -> (the Evaluate answer as a google.protobuf.Value, its CEL type).
EVALUATIONS = {
    "size(v) > 0": (struct_pb2.Value(bool_value=True), "bool"),
    f"v[{N - 1}]": (struct_pb2.Value(number_value=LAST), "double"),
    "v.size() + int(v[7] * 2.0)": (struct_pb2.Value(number_value=N + 7), "int"),
    f"size(v) == {N} && v[123] == 61.5 && v[{N - 1}] > v[0]": (
        struct_pb2.Value(bool_value=True),
        "bool",
    ),
}


def _gated_tree() -> bt.BehaviorTree:
    """gate (breakpoint AFTER: v is written while it waits), then a condition and a Data
    node over v: reader runs only if its condition holds, n = N + (N - 1)."""
    ids = Counter()
    gate = task(ids, "noop", name="gate")
    gate.decorators.breakpoint = bt.BREAKPOINT_TYPE_AFTER
    reader = task(ids, "noop", name="reader")
    reader.decorators.condition.CopyFrom(cel(f"size(v) == {N} && v[{N - 1}] == {LAST}"))
    write = bt.DataNode.CreateOrUpdate(
        blackboard_key="n", cel_expression=f"size(v) + int(v[{N - 1}] * 2.0)"
    )
    count = bt.Node(id=ids(), name="count", data=bt.DataNode(create_or_update=write))
    return tree(seq(ids, gate, reader, count, name="root"))


def test_a_multi_megabyte_value_is_read_everywhere_without_holding_the_loop(cell: Cell) -> None:
    address = cell.executive.address
    session = Session(cell, _gated_tree())
    session.start()
    assert session.until_stop()[-1] == ("op", "SUSPENDED", "gate", "breakpoint AFTER")
    value = packed(big_list())
    assert value.ByteSize() > 3_500_000
    figures: dict[str, LoopFigures] = {}

    loop_figures_sync(address, reset=True)
    request = bb.UpdateValueRequest(operation=session.name, key="v", value=value)
    written = cell.board.UpdateValue(request, timeout=60)
    assert written.value.type_url == value.type_url and written.value.value == value.value
    figures["UpdateValue"] = loop_figures_sync(address, reset=True)

    for round_ in (1, 2):  # the second reads it again (its CEL form is not kept)
        for text, (expected, cel_type) in EVALUATIONS.items():
            answer = cell.board.Evaluate(
                bb.EvaluateRequest(operation=session.name, cel_expression=text), timeout=60
            )
            assert (answer.value, answer.cel_type) == (expected, cel_type), text
            figures[f"Evaluate {text!r} ({round_})"] = loop_figures_sync(address, reset=True)

    got = cell.board.GetValue(bb.GetValueRequest(operation=session.name, key="v"), timeout=60)
    assert got.value.value == value.value
    numbers = struct_pb2.ListValue()
    assert got.value.Unpack(numbers)
    assert len(numbers.values) == N and numbers.values[N - 1].number_value == LAST
    figures["GetValue"] = loop_figures_sync(address, reset=True)

    session.resume()
    events = session.until_stop()
    assert ("reader", "SUCCEEDED") in events and ("count", "SUCCEEDED") in events, events
    assert events[-1] == ("op", "SUCCEEDED"), events
    figures["the tree's condition and Data node"] = loop_figures_sync(address, reset=True)
    n = cell.board.GetValue(bb.GetValueRequest(operation=session.name, key="n"), timeout=10)
    count = wrappers_pb2.Int64Value()
    assert n.value.Unpack(count) and count.value == N + N - 1

    print()
    for what, measured in figures.items():
        print(f"  {what}: {measured}")
    for what, measured in figures.items():
        assert measured.hold <= LOOP_LAG_LIMIT, f"{what}: {measured}"


def test_a_corrupt_big_value_is_refused_and_the_executive_keeps_answering(cell: Cell) -> None:
    session = Session(cell, _gated_tree())
    session.start()
    assert session.until_stop()[-1][:2] == ("op", "SUSPENDED")
    whole = packed(big_list())
    broken = any_pb2.Any(type_url=whole.type_url, value=whole.value[:-3])  # cut mid-field
    request = bb.UpdateValueRequest(operation=session.name, key="v", value=broken)
    with pytest.raises(grpc.RpcError) as refused:
        cell.board.UpdateValue(request, timeout=60)
    assert refused.value.code() == grpc.StatusCode.INVALID_ARGUMENT
    assert refused.value.details() == "value: not a valid google.protobuf.ListValue"
    keys = cell.board.ListValues(bb.ListValuesRequest(operation=session.name), timeout=10)
    assert "v" not in [item.key for item in keys.values]
    answer = cell.board.Evaluate(
        bb.EvaluateRequest(operation=session.name, cel_expression="1 + 1"), timeout=10
    )
    assert answer.value.number_value == 2


# In-process: what the executive's answers rest on.


def test_pieces_parse_to_the_same_message() -> None:
    numbers = big_list()
    data = numbers.SerializeToString()
    whole = struct_pb2.ListValue.FromString(data)
    pieces = struct_pb2.ListValue()
    cel_values.merge_in_pieces(pieces, data)
    assert pieces == whole
    mixed = struct_pb2.Struct()
    for i in range(20_000):
        mixed.fields[f"k{i}"].number_value = i
    mixed.fields["k7"].list_value.extend([1.0, "a", True, None])
    mixed.fields["k8"].struct_value.fields["x"].string_value = "y"
    for piece in (100, 1000, 64 * 1024):
        merged = struct_pb2.Struct()
        cel_values.merge_in_pieces(merged, mixed.SerializeToString(), piece)
        assert merged == mixed, piece
    unpacked = cel_values.unpack_paced(packed(numbers))
    assert unpacked == numbers
    with pytest.raises(cel_values.ConversionError, match="cannot unpack Any of type"):
        cel_values.unpack_paced(any_pb2.Any(type_url=packed(numbers).type_url, value=data[:-3]))


def _board(*scopes: str) -> Blackboard:
    board = Blackboard(cel_values.unpack_any)
    for scope in scopes:
        board.set_any(f"{scope}v" if scope else "v", packed(big_list()))
    return board


def test_sliced_reads_give_what_a_whole_conversion_gives() -> None:
    reference = {"v": cel_values.message_to_cel(big_list())}
    texts = [*EVALUATIONS, "v", "v[3] + v[4]", "v.exists(x, x == 2.5) || true"]

    async def both() -> list[tuple[object, object]]:
        board = _board("", "call/")
        scoped = ScopedBlackboard(board, "call")
        found = []
        for text in texts:
            expression = compile_expression(text)
            expected = await expression.evaluate_async(reference)
            found.append((await expression.evaluate_async(board), expected))
            found.append((await expression.evaluate_async(scoped), expected))
        return found

    for got, expected in asyncio.run(both()):
        assert type(got) is type(expected) and got == expected


def test_a_big_value_is_not_kept_in_cel_form_and_is_not_converted_inline() -> None:
    board = _board("")
    assert board.bytes > CACHE_MAX_BYTES
    expression = compile_expression("size(v) > 0")
    with pytest.raises(CelCostError, match="cel inline cost"):
        expression.evaluate(board)  # synchronous: only the inline share, on the caller
    gc.collect()
    before = len(gc.get_objects())
    assert asyncio.run(expression.evaluate_async(board))
    gc.collect()
    assert len(gc.get_objects()) - before < N // 10  # not 350,000 CEL values kept


def test_a_big_cel_result_written_by_a_data_node_is_read_back_in_slices() -> None:
    board = Blackboard(cel_values.unpack_any)
    numbers = cel_values.message_to_cel(big_list())
    board.set_cel("w", numbers)  # what a Data node does with its result
    del numbers
    assert board.bytes > CACHE_MAX_BYTES
    expression = compile_expression(f"size(w) == {N} && w[{N - 1}] == {LAST}")
    with pytest.raises(CelCostError, match="cel inline cost"):
        expression.evaluate(board)  # not kept in CEL form: converted again, in slices
    assert asyncio.run(expression.evaluate_async(board))

"""btexec's CEL engine: the gap fixes, errors, fast paths, bounds and message semantics."""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterator, Mapping
from typing import Any

import pytest
from btexec.server.cel import (
    MAX_EXPRESSION_LENGTH,
    CelCompileError,
    CelError,
    CelEvaluationError,
    compile_expression,
    evaluator,
)
from btexec.server.cel_values import message_to_cel
from celpy import celtypes as ct
from google.protobuf import any_pb2, struct_pb2, wrappers_pb2

from tests.cel.messages import Point, Sample


def ev(text: str, variables: Mapping[str, Any] | None = None) -> Any:
    return compile_expression(text).evaluate(variables or {})


def ev_bool(text: str, variables: Mapping[str, Any] | None = None) -> bool:
    return compile_expression(text).evaluate_bool(variables or {})


class ReadOnlyBlackboard(Mapping[str, Any]):
    """A Mapping that only allows reads by key, and counts them."""

    def __init__(self, values: dict[str, Any]) -> None:
        self.data = values
        self.reads: list[str] = []

    def __getitem__(self, key: str) -> Any:
        self.reads.append(key)
        return self.data[key]

    def __iter__(self) -> Iterator[str]:
        raise AssertionError("the engine must not iterate the blackboard")

    def __len__(self) -> int:
        raise AssertionError("the engine must not size the blackboard")


# --------------------------------------------------------------------------- numeric gaps

NUMBERS = {
    "count": ct.IntType(2),
    "x": ct.IntType(1),
    "score": ct.DoubleType(0.9),
    "u": ct.UintType(3),
}


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("1 < 1.5", True),
        ("1.5 > 1", True),
        ("2 > 1.5", True),
        ("1 <= 1.0", True),
        ("2 >= 2.5", False),
        ("count > 0.5", True),
        ("0.5 < count", True),
        ("x == 1.0", True),
        ("1.0 == x", True),
        ("x != 1.0", False),
        ("x != 1.5", True),
        ("score > 1", False),
        ("1 < score", False),
        ("u > 2.5", True),
        ("u == 3", True),
        ("3 == u", True),
        ("u > x", True),
        ("dyn(1) == 1u", True),
        ("[1, 2] == [1.0, 2u]", True),
        ("{'a': 1} == {'a': 1.0}", True),
        ("1.0 in [1, 2]", True),
        ("count in [2.0]", True),
        ("{1: 'a'}[1u] == 'a'", True),
        ("{1u: 'a'}[1] == 'a'", True),
        ("{1: 'a'}[1.0] == 'a'", True),
        ("1 == 'a'", False),
        ("'a' != 1", True),
        ("[1, 'a'] == [1, 'a']", True),
        ("0.0 / 0.0 == 0.0 / 0.0", False),
        ("0.0 / 0.0 != 0.0 / 0.0", True),
        ("1.0 / 0.0 > 1e308", True),
        ("9223372036854775807 < 9223372036854777857.0", True),
    ],
)
def test_mixed_numeric_comparisons_work_in_both_orders(text: str, expected: bool) -> None:
    assert ev_bool(text, NUMBERS) is expected


def test_bare_celpy_still_has_the_gap_btexec_fixes() -> None:
    import celpy
    from celpy.evaluation import CELEvalError

    environment = celpy.Environment()
    program = environment.program(environment.compile("1 < 1.5"))
    with pytest.raises(CELEvalError):
        program.evaluate({})
    assert ev_bool("1 < 1.5") is True


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("'a' < 1", "no such overload: string < int"),
        ("[1] < [2]", "no such overload: list < list"),
        ("null < 1", "no such overload: null_type < int"),
        ("1 + 1u", "no such overload: int + uint"),
        ("count + 0.5", "no such overload: int + double"),
        ("true + 1", "no such overload: bool + int"),
        ("1 / 0", "division by zero"),
        ("9223372036854775807 + 1", "overflow"),
    ],
)
def test_type_errors_are_short_and_name_the_types(text: str, message: str) -> None:
    with pytest.raises(CelEvaluationError) as caught:
        ev(text, NUMBERS)
    assert caught.value.message.startswith(message)
    assert len(caught.value.message) < 120


def test_same_kind_arithmetic_still_works() -> None:
    assert ev("count + 1", NUMBERS) == 3
    assert ev("score * 2.0", NUMBERS) == pytest.approx(1.8)
    assert ev("'a' + 'b'") == "ab"
    assert ev("[1] + [2]") == [1, 2]
    assert isinstance(ev("7 / 2"), ct.IntType) and ev("7 / 2") == 3


# --------------------------------------------------------------------------- errors


def test_unknown_key_names_the_key_and_not_the_blackboard() -> None:
    big = {f"key_{i}": ct.StringType("x" * 200) for i in range(50)}
    with pytest.raises(CelEvaluationError) as caught:
        ev("foo > 1", big)
    assert caught.value.message == "unknown blackboard key 'foo'"
    assert caught.value.expression == "foo > 1"
    assert "key_1" not in str(caught.value)


def test_unknown_key_inside_a_macro_and_a_selection() -> None:
    with pytest.raises(CelEvaluationError, match=r"^unknown blackboard key 'limit'$"):
        ev("[1, 2].exists(i, i > limit)")
    with pytest.raises(CelEvaluationError, match=r"^unknown blackboard key 'pose_result'$"):
        ev("pose_result.score > 0.75")


def test_no_such_field_names_field_and_message_type() -> None:
    variables = {"pose_result": message_to_cel(Sample(d=1.0))}
    with pytest.raises(CelEvaluationError) as caught:
        ev("pose_result.scroe > 0.75", variables)
    assert caught.value.message == "no such field 'scroe' on btexec.test.cel.v1.Sample"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("m.names[3]", "index 3 out of range for a list of size 1"),
        ("m.counts['zz']", "no such key: 'zz'"),
        ("m.counts.zz", "no such key 'zz' in map"),
        ("m.d.x", "double has no fields (selecting 'x')"),
        ("m.values[1.5]", "list index 1.5 is not a whole number"),
        ("m['d']", "no such overload: btexec.test.cel.v1.Sample[string] (select fields with '.')"),
        ("int('abc')", "int(): "),
        ("m.s.startsWith(1)", "no such overload: startsWith(string, int)"),
        ("m.d ? 1 : 2", "no such overload: the condition of ?: is double, not bool"),
    ],
)
def test_evaluation_error_messages(text: str, message: str) -> None:
    variables = {"m": message_to_cel(Sample(d=1.0, names=["a"], counts={"a": 1}, s="x"))}
    with pytest.raises(CelEvaluationError) as caught:
        ev(text, variables)
    assert caught.value.message.startswith(message)


def test_not_a_bool_names_expression_and_type() -> None:
    with pytest.raises(CelEvaluationError) as caught:
        ev_bool("1 + 2")
    assert caught.value.message == "expression '1 + 2' is int, not bool"
    with pytest.raises(CelEvaluationError, match=r"^expression 'name' is string, not bool$"):
        ev_bool("name", {"name": ct.StringType("x")})
    with pytest.raises(CelEvaluationError, match=r"is btexec.test.cel.v1.Point, not bool"):
        ev_bool("p", {"p": message_to_cel(Point())})


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("a +", "syntax error at line 1, column 3: unexpected end of expression"),
        ("x.score >> 2", "syntax error at line 1, column 10: unexpected '>'"),
        ("a ==\n  #", "syntax error at line 2, column 3: unexpected character '#'"),
        ("", "expression is empty"),
        ("   ", "expression is empty"),
        ("nofn(1)", "unknown function 'nofn' at line 1, column 1"),
        ("x.frobnicate()", "unknown function 'frobnicate' at line 1, column 3"),
        ("has(x)", "has() takes one field selection such as has(msg.field)"),
        ("has(x.y, z)", "has() takes one field selection"),
        ("l.exists(y)", "exists() takes 2 or 3 arguments, got 1 at line 1, column 3"),
        ("l.all(i, i, i > 0)", "the two variables of all() must differ"),
        ("l.transformList(i)", "transformList() takes 3 or 4 arguments, got 1"),
        ("l.map(1, 2)", "the first argument of map() must be a variable name"),
        ("'\\q'", "invalid literal at line 1, column 1: invalid escape '\\\\q'"),
        ("18446744073709551616u", "invalid literal '18446744073709551616u'"),
    ],
)
def test_compile_errors_keep_the_position(text: str, message: str) -> None:
    with pytest.raises(CelCompileError) as caught:
        compile_expression(text)
    assert caught.value.message.startswith(message)


def test_unchecked_mode_leaves_unknown_functions_to_run_time() -> None:
    assert compile_expression("f_unknown(17) || true", check=False).evaluate_bool({}) is True
    with pytest.raises(CelEvaluationError, match=r"^unknown function 'f_unknown'$"):
        compile_expression("f_unknown(17)", check=False).evaluate({})


def test_errors_are_absorbed_by_logic_as_cel_says() -> None:
    assert ev_bool("missing || true") is True
    assert ev_bool("true || missing") is True
    assert ev_bool("false && missing") is False
    assert ev_bool("missing && false") is False
    with pytest.raises(CelEvaluationError, match=r"unknown blackboard key 'missing'"):
        ev_bool("missing && true")


def test_compile_error_is_a_cel_error_with_text() -> None:
    with pytest.raises(CelError) as caught:
        compile_expression("1 +")
    assert isinstance(caught.value, CelCompileError)
    assert caught.value.expression == "1 +"
    with pytest.raises(CelCompileError, match=r"must be a string"):
        compile_expression(3)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- bounds


def test_absurdly_long_expression_is_rejected_at_compile_time() -> None:
    text = " || ".join(["true"] * 1200)
    assert len(text) > MAX_EXPRESSION_LENGTH
    with pytest.raises(CelCompileError) as caught:
        compile_expression(text)
    assert caught.value.message == (
        f"expression is {len(text)} characters long; the limit is {MAX_EXPRESSION_LENGTH}"
    )
    assert compile_expression(" || ".join(["false"] * 300)).evaluate_bool({}) is False


def test_too_deep_nesting_is_rejected_at_compile_time() -> None:
    text = "[" * 300 + "1" + "]" * 300
    with pytest.raises(CelCompileError, match=r"^expression nests too deeply \(\d+ levels"):
        compile_expression(text)
    assert ev("(" * 100 + "1" + ")" * 100) == 1
    assert ev("+".join(["1"] * 150)) == 150


def test_duration_strings_cannot_take_exponential_time() -> None:
    expression = compile_expression("duration(text) > duration('1s')")
    # celpy 0.5.0's own parse took 2.9 s for 24 letters, doubling with each: these 40-odd
    # would take days, so a regression fails by the test timeout, with no clock read here.
    for text in ["a" * 40 + "!", "1" * 30 + "a" * 30 + "!", "1h" * 31 + "!"]:
        with pytest.raises(CelEvaluationError, match=r"^invalid duration"):
            expression.evaluate({"text": ct.StringType(text)})
    with pytest.raises(CelEvaluationError, match=r"^invalid duration: 100 characters \(limit"):
        expression.evaluate({"text": ct.StringType("1s" * 50)})
    with pytest.raises(CelEvaluationError, match=r"^duration out of range"):
        ev("duration('999999999999s')")


@pytest.mark.parametrize(
    ("text", "seconds"),
    [
        ("1h30m", 5400.0),
        ("1.5s", 1.5),
        ("-2m", -120.0),
        ("100ms", 0.1),
        ("250us", 0.00025),
        ("1µs", 0.000001),
        ("0", 0.0),
        ("+3s", 3.0),
        ("1h1m1s1ms", 3661.001),
    ],
)
def test_duration_parses_cel_forms(text: str, seconds: float) -> None:
    value = ev(f"duration('{text}')")
    assert isinstance(value, ct.DurationType)
    assert value.total_seconds() == pytest.approx(seconds)


def test_timestamp_forms_and_guard() -> None:
    assert str(ev("timestamp(0)")) == "1970-01-01T00:00:00Z"
    assert ev_bool("timestamp('2024-01-01T00:00:00Z') > timestamp(0)")
    assert ev_bool("timestamp(timestamp(5)) == timestamp(5)")
    with pytest.raises(CelEvaluationError, match=r"^invalid timestamp: 70 characters"):
        ev("timestamp(t)", {"t": ct.StringType("1" * 70)})
    assert ev("duration('1500ms').getMilliseconds()") == 500


def test_environment_keeps_a_higher_recursion_limit() -> None:
    before = sys.getrecursionlimit()
    sys.setrecursionlimit(max(before, 4000))
    try:
        compile_expression("x", container="btexec.test.recursion")  # a new Environment
        assert sys.getrecursionlimit() == max(before, 4000)
    finally:
        sys.setrecursionlimit(before)


# --------------------------------------------------------------------------- fast paths


class ExplodingRunner:
    def evaluate(self, context: Any) -> Any:
        raise AssertionError("celpy must not run for a literal condition")


@pytest.mark.parametrize(("text", "value"), [("true", True), ("false", False), ("  true\n", True)])
def test_literal_conditions_skip_the_engine(text: str, value: bool) -> None:
    expression = compile_expression(text)
    blackboard = ReadOnlyBlackboard({})
    assert expression.evaluate_bool(blackboard) is value
    assert expression.evaluate(blackboard) == value
    assert isinstance(expression.evaluate(blackboard), ct.BoolType)
    assert blackboard.reads == []
    assert expression.text == text


def test_bare_key_reads_the_key_once_without_celpy(monkeypatch: pytest.MonkeyPatch) -> None:
    expression = compile_expression("has_failed")
    monkeypatch.setattr(evaluator._Runner, "evaluate", ExplodingRunner.evaluate)
    blackboard = ReadOnlyBlackboard({"has_failed": ct.BoolType(False)})
    assert expression.evaluate_bool(blackboard) is False
    assert expression.evaluate(blackboard) == ct.BoolType(False)
    assert blackboard.reads == ["has_failed", "has_failed"]
    with pytest.raises(CelEvaluationError, match=r"^expression 'has_failed' is int, not bool$"):
        expression.evaluate_bool({"has_failed": ct.IntType(1)})


def test_bare_key_that_is_missing_gets_the_engines_answer() -> None:
    with pytest.raises(CelEvaluationError, match=r"^unknown blackboard key 'has_failed'$"):
        compile_expression("has_failed").evaluate_bool({})
    assert compile_expression("int").evaluate({}) is ct.IntType  # a type name, not a key


def test_blackboard_is_read_by_key_only_and_each_key_once() -> None:
    values = {
        "pose_result": message_to_cel(Sample(d=0.9, point=Point(z=0.5))),
        "limit": ct.DoubleType(0.75),
        "other": ct.IntType(1),
    }
    blackboard = ReadOnlyBlackboard(values)
    text = "pose_result.d > limit && pose_result.point.z < 1.0 && pose_result.d > limit"
    assert compile_expression(text).evaluate_bool(blackboard) is True
    assert sorted(blackboard.reads) == ["limit", "pose_result"]


def test_comprehension_variables_shadow_blackboard_keys() -> None:
    variables = {"p": ct.IntType(100), "m": message_to_cel(Sample(values=[1.0, 2.0]))}
    assert ev_bool("m.values.exists(p, p == 2.0)", variables) is True
    assert ev_bool("m.values.all(v, v < p)", variables) is True
    assert ev("m.values.map(v, v * 2.0)", variables) == [2.0, 4.0]


def test_evaluation_is_safe_from_several_threads() -> None:
    expression = compile_expression("m.values.exists(v, v > limit) && m.d > 0.5")
    wrong: list[Any] = []

    def work(limit: float) -> None:
        variables = {"m": message_to_cel(Sample(d=0.9, values=[1.0, 2.0])), "limit": limit}
        expected = limit < 2.0
        for _ in range(200):
            variables["limit"] = ct.DoubleType(limit)
            if expression.evaluate_bool(variables) is not expected:
                wrong.append(limit)

    threads = [threading.Thread(target=work, args=(limit,)) for limit in (0.5, 1.5, 2.5, 3.5)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert wrong == []


# --------------------------------------------------------------------------- messages


def test_int64_stays_an_integer_and_enums_are_ints() -> None:
    variables = {"m": message_to_cel(Sample(i64=1_700_000_000_123_456_789, color=2))}
    assert ev_bool("m.i64 == 1700000000123456789", variables)
    assert ev_bool("m.i64 > 0", variables)
    assert isinstance(ev("m.i64", variables), ct.IntType)
    assert ev_bool("m.color == 2", variables)


def test_absent_fields_read_as_defaults() -> None:
    variables = {"m": message_to_cel(Sample())}
    assert ev_bool("m.d == 0.0 && m.i32 == 0 && m.u64 == 0u && m.s == '' && !m.b", variables)
    assert ev_bool("m.point.x == 0.0", variables)
    assert ev_bool("m.values.size() == 0 && m.counts.size() == 0", variables)
    assert ev_bool("m.maybe_int == null && m.anything == null", variables)
    assert ev_bool("m.stamp == timestamp(0) && m.took == duration('0s')", variables)
    assert ev_bool("m.color == 0 && m.by == b''", variables)


def test_has_follows_field_presence() -> None:
    message = Sample(d=1.5, point=Point(), values=[1.0], maybe_bool=wrappers_pb2.BoolValue())
    variables = {"m": message_to_cel(message)}
    assert ev_bool("has(m.d) && has(m.point) && has(m.values) && has(m.maybe_bool)", variables)
    assert ev_bool("!has(m.i32) && !has(m.target) && !has(m.names) && !has(m.maybe_int)", variables)
    assert ev_bool("has(m.point.x) == false", variables)
    with pytest.raises(CelEvaluationError, match=r"no such field 'nope' on btexec.test.cel.v1"):
        ev_bool("has(m.nope)", variables)
    assert ev_bool("has({'a': 1}.a) && !has({'a': 1}.b)")


def test_any_is_unpacked_and_wrappers_are_plain_values() -> None:
    payload = any_pb2.Any()
    payload.Pack(Point(x=9.0))
    variables = {
        "m": message_to_cel(Sample(payload=payload, maybe_int=wrappers_pb2.Int64Value(value=4))),
        "counter": message_to_cel(wrappers_pb2.Int64Value(value=2)),
        "has_failed": message_to_cel(wrappers_pb2.BoolValue(value=False)),
    }
    assert ev_bool("m.payload.x == 9.0 && m.maybe_int == 4", variables)
    assert ev_bool("counter < 3", variables)
    assert ev_bool("!has_failed", variables)
    assert compile_expression("has_failed").evaluate_bool(variables) is False


def test_list_value_on_the_blackboard_is_indexable() -> None:
    values = struct_pb2.ListValue()
    values.extend([True, 2.0, "three"])
    variables = {"result": message_to_cel(values)}
    assert ev_bool("result[0]", variables) is True
    assert ev_bool("result[1] == 2", variables) is True
    assert ev("result[2]", variables) == "three"
    assert ev("size(result)", variables) == 3


def test_messages_compare_by_type_and_fields() -> None:
    variables = {
        "a": message_to_cel(Point(x=1.0)),
        "b": message_to_cel(Point(x=1.0)),
        "c": message_to_cel(Point(x=2.0)),
        "s": message_to_cel(Sample()),
    }
    assert ev_bool("a == b && a != c", variables)
    assert ev_bool("s.point == s.point", variables)
    assert ev_bool("a != {'x': 1.0}", variables)


def test_string_and_bytes_literal_escapes() -> None:
    assert ev(r"'\x41\X42\u0043\101\?\`'") == "ABCA?`"
    assert ev("'''a\nb'''") == "a\nb"
    assert ev(r"b'\xff\000'") == b"\xff\x00"
    assert ev(r"r'\n'") == "\\n"


@pytest.mark.parametrize("text", ["nofn(1)", "'\\q'", "[" * 500 + "]" * 500, "a +"])
def test_every_compile_error_carries_the_expression(text: str) -> None:
    with pytest.raises(CelCompileError) as caught:
        compile_expression(text)
    assert caught.value.expression == text


def test_nested_comprehensions_have_a_step_budget(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(evaluator, "MAX_COMPREHENSION_STEPS", 1000)
    items = {"l": ct.ListType([ct.IntType(i) for i in range(20)])}
    assert ev_bool("l.all(a, l.exists(b, b >= a))", items) is True  # 20 + 20*20/2 steps
    with pytest.raises(CelEvaluationError) as caught:  # 20 + 400 + 8000 steps
        compile_expression("l.all(a, l.all(b, l.all(c, true)))").evaluate(items, max_cost=10**8)
    assert caught.value.message == "expression too costly: over 1000 comprehension steps"
    with pytest.raises(CelEvaluationError, match="too costly"):
        compile_expression("l.map(a, l.map(b, l.map(c, c)))").evaluate(items, max_cost=10**8)

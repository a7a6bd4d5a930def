"""CEL for btexec: celpy's interpreter behind a small interface, with btexec's fixes.

``compile_expression(text)`` parses once (when an operation is created) and returns an
:class:`Expression`; ``evaluate(variables)`` runs it over a mapping of blackboard keys to
already-converted celpy values (see ``cel_values.message_to_cel``).

What btexec adds to celpy 0.5.0 (see ../shared/notes/cel.md):

* Numbers compare across int, uint and double in both operand orders (``1 < 1.5``,
  ``count > 0.5``, ``x == 1.0``), also inside lists, maps and ``in``; values of different
  types are unequal rather than an error (CEL's heterogeneous equality). Mixed-type arithmetic
  (``1 + 1u``, ``1.5 + 1``) is an error, as the spec says, with a hint to convert.
* Short, human errors: "unknown blackboard key 'foo'", "no such field 'scroe' on
  pkg.PoseResult", "index 3 out of range for a list of size 3" — never the whole activation.
* Bounded cost: at most :data:`MAX_COMPREHENSION_STEPS` comprehension steps per evaluation;
  expressions over :data:`MAX_EXPRESSION_LENGTH` characters or nested deeper
  than :data:`MAX_NESTING_DEPTH` are rejected at compile time; ``duration()`` parses its
  string with a linear-time pattern instead of celpy's exponential one; ``timestamp()``
  strings are length-limited. Unknown functions and malformed macros are compile errors
  (what a type checker would say; unchecked CEL makes them run-time errors, ``check=False``).
  ``matches()`` still uses Python's backtracking ``re`` on the pattern given: not bounded.
* Messages (``cel_values.MessageValue``) read absent fields as their defaults and answer
  ``has(m.f)`` from field presence; ``all``/``exists``/``exists_one`` follow CEL's error
  rules; comprehension variables shadow blackboard keys; ``0.0/0.0`` is NaN; string and
  bytes literals decode every CEL escape (celpy 0.5.0 drops some, and newlines in '''...''').
* Blackboard keys must be CEL identifiers; a plain ``dict`` with dotted names ("a.b") is
  still resolved the celpy way (the conformance tests use that).
* Speed: literal conditions (``true``, ``false``, a bare key) skip celpy; the parse tree is
  compacted (pass-through grammar nodes removed) and literals pre-built at compile time;
  the variables mapping is read lazily, per name, never copied; ``&&``/``||`` short-circuit.

Engine choices: celpy's tree-walking interpreter (``InterpretedRunner`` subclass), never the
``CompiledRunner`` (module globals, no custom functions). One shared ``celpy.Environment``;
compiling holds a lock (celpy's parser stores the text on a shared object); evaluation
builds a fresh evaluator and activation per call and touches no shared mutable state, so it
is safe from any thread, although btexec evaluates on the asyncio loop thread only.
``celpy.Environment()`` calls ``sys.setrecursionlimit(2500)``; btexec creates it once and
keeps the higher of that and the limit already set.
"""

from __future__ import annotations

import datetime
import decimal
import math
import operator
import re
import sys
import threading
from collections.abc import Callable, Mapping
from typing import Any, Protocol, cast

import celpy
import lark
from btexec.server.cel_values import (
    ConversionError,
    MessageValue,
    cel_type_name,
    field_default,
    has_field,
    is_integral,
)
from celpy import celtypes
from celpy.celparser import CELParseError
from celpy.evaluation import (
    Activation,
    CELEvalError,
    Evaluator,
    NameContainer,
    Referent,
    base_functions,
)

__all__ = [
    "MAX_COMPREHENSION_STEPS",
    "MAX_EXPRESSION_LENGTH",
    "MAX_NESTING_DEPTH",
    "CelCompileError",
    "CelError",
    "CelEvaluationError",
    "Expression",
    "compile_expression",
]

MAX_EXPRESSION_LENGTH = 4096
"""Longest expression text accepted (characters); conditions are one-liners."""

MAX_NESTING_DEPTH = 400
"""Deepest (compacted) parse tree accepted; keeps evaluation well inside the recursion limit."""

MAX_COMPREHENSION_STEPS = 100_000
"""Most comprehension (all/exists/map/filter ...) iterations one evaluation may take, nested
ones included; bounds ``l.all(a, l.all(b, l.all(c, ...)))`` over long lists."""

_MAX_TIME_TEXT = 64  # duration()/timestamp() string arguments


class CelError(Exception):
    """A CEL problem; ``message`` is short and human and never embeds the blackboard."""

    def __init__(self, message: str, expression: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.expression = expression

    def __str__(self) -> str:
        return self.message


class CelCompileError(CelError):
    """The text is not a valid expression (syntax, length, unknown function ...)."""


class CelEvaluationError(CelError):
    """Evaluating failed: unknown key, no such field, wrong types, not a bool ..."""


class UnknownKeyError(CelEvaluationError):
    """The expression reads a blackboard key that is not there (`key` names it)."""

    def __init__(self, key: str, expression: str | None = None) -> None:
        super().__init__(f"unknown blackboard key {key!r}", expression)
        self.key = key


class Expression(Protocol):
    """A compiled expression; evaluate it any number of times."""

    text: str

    def evaluate(self, variables: Mapping[str, Any]) -> Any:
        """The celpy value of the expression; raises :class:`CelEvaluationError`."""
        ...

    def evaluate_bool(self, variables: Mapping[str, Any]) -> bool:
        """The expression as a condition; raises :class:`CelEvaluationError` if not a bool."""
        ...


# --------------------------------------------------------------------------- functions

_TRUE = celtypes.BoolType(True)
_FALSE = celtypes.BoolType(False)
_BOOLS = (bool, celtypes.BoolType)


def _tn(value: Any) -> str:
    return cel_type_name(value)


def _order_kind(value: Any) -> str | None:
    if isinstance(value, _BOOLS):
        return "bool"
    if isinstance(value, int | float):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, bytes):
        return "bytes"
    if isinstance(value, datetime.datetime):
        return "timestamp"
    if isinstance(value, datetime.timedelta):
        return "duration"
    return None


def _key_candidates(key: Any) -> tuple[Any, ...]:
    """The map keys equal to ``key`` under CEL's numeric equality (1 == 1u == 1.0)."""
    if isinstance(key, _BOOLS) or not isinstance(key, int | float):
        return (key,)
    if isinstance(key, float) and not is_integral(key):
        return ()
    number = int(key)
    found: list[Any] = []
    if -(2**63) <= number < 2**63:
        found.append(int.__new__(celtypes.IntType, number))
    if 0 <= number < 2**64:
        found.append(int.__new__(celtypes.UintType, number))
    if isinstance(key, celtypes.UintType):
        found.reverse()
    return tuple(found)


def _map_get(mapping: dict[Any, Any], key: Any) -> tuple[bool, Any]:
    for candidate in _key_candidates(key):
        try:
            if dict.__contains__(mapping, candidate):
                return True, mapping[candidate]
        except TypeError:  # celpy's int/uint keys refuse to compare with each other
            continue
    return False, None


def _map_equal(a: dict[Any, Any], b: dict[Any, Any]) -> bool:
    if len(a) != len(b):
        return False
    for key, value in a.items():
        found, other = _map_get(b, key)
        if not found or not _equal(value, other):
            return False
    return True


def _equal(a: Any, b: Any) -> bool:
    """CEL equality: numbers by value across int/uint/double, other types must match."""
    if isinstance(a, _BOOLS) or isinstance(b, _BOOLS):
        return isinstance(a, _BOOLS) and isinstance(b, _BOOLS) and bool(a) == bool(b)
    if isinstance(a, int | float):
        if not isinstance(b, int | float):
            return False
        if isinstance(a, float) or isinstance(b, float):
            return float(a) == float(b)
        return int(a) == int(b)
    if isinstance(b, int | float):
        return False
    if isinstance(a, str):
        return isinstance(b, str) and str(a) == str(b)
    if isinstance(a, bytes):
        return isinstance(b, bytes) and bytes(a) == bytes(b)
    if a is None or b is None:
        return a is None and b is None
    if isinstance(a, list):
        return (
            isinstance(b, list)
            and len(a) == len(b)
            and all(_equal(x, y) for x, y in zip(a, b, strict=True))
        )
    if isinstance(a, MessageValue) or isinstance(b, MessageValue):
        return (
            isinstance(a, MessageValue)
            and isinstance(b, MessageValue)
            and a.type_name == b.type_name
            and _map_equal(a, b)
        )
    if isinstance(a, dict):
        return isinstance(b, dict) and _map_equal(a, b)
    if isinstance(a, datetime.datetime):
        return isinstance(b, datetime.datetime) and a == b
    if isinstance(a, datetime.timedelta):
        return isinstance(b, datetime.timedelta) and a == b
    if isinstance(a, type) or isinstance(b, type):
        return a is b
    try:
        return bool(a == b)
    except TypeError:
        return False


def _eq(a: Any, b: Any) -> Any:
    if isinstance(a, CELEvalError):
        return a
    if isinstance(b, CELEvalError):
        return b
    return _TRUE if _equal(a, b) else _FALSE


def _ne(a: Any, b: Any) -> Any:
    if isinstance(a, CELEvalError):
        return a
    if isinstance(b, CELEvalError):
        return b
    return _FALSE if _equal(a, b) else _TRUE


def _ordering(compare: Callable[[Any, Any], bool], symbol: str) -> Callable[[Any, Any], Any]:
    def ordered(a: Any, b: Any) -> Any:
        if isinstance(a, CELEvalError):
            return a
        if isinstance(b, CELEvalError):
            return b
        kind = _order_kind(a)
        if kind is None or kind != _order_kind(b):
            return CELEvalError(f"no such overload: {_tn(a)} {symbol} {_tn(b)}")
        if kind == "number":
            if isinstance(a, float) or isinstance(b, float):
                return _TRUE if compare(float(a), float(b)) else _FALSE  # as cel-spec: lossy
            return _TRUE if compare(int(a), int(b)) else _FALSE
        return _TRUE if compare(a, b) else _FALSE

    return ordered


def _num_kind(value: Any) -> str | None:
    if isinstance(value, _BOOLS):
        return "bool"
    if isinstance(value, celtypes.UintType):
        return "uint"
    if isinstance(value, int):
        return "int"
    if isinstance(value, float):
        return "double"
    return None


_MAX_DURATION_SECONDS = 315_576_000_000  # google.protobuf.Duration's range


def _arithmetic(compute: Callable[[Any, Any], Any], symbol: str) -> Callable[[Any, Any], Any]:
    def arithmetic(a: Any, b: Any) -> Any:
        if isinstance(a, CELEvalError):
            return a
        if isinstance(b, CELEvalError):
            return b
        kind_a, kind_b = _num_kind(a), _num_kind(b)
        if "bool" in (kind_a, kind_b) or (
            kind_a is not None and kind_b is not None and kind_a != kind_b
        ):
            hint = (
                " (convert one side, e.g. with double() or int())"
                if "bool" not in (kind_a, kind_b)
                else ""
            )
            return CELEvalError(f"no such overload: {_tn(a)} {symbol} {_tn(b)}{hint}")
        result = compute(a, b)
        if isinstance(result, datetime.timedelta) and not (
            -_MAX_DURATION_SECONDS <= result.days * 86_400 + result.seconds <= _MAX_DURATION_SECONDS
        ):
            return CELEvalError(f"duration out of range: {_tn(a)} {symbol} {_tn(b)}")
        return result

    return arithmetic


def _divide(a: Any, b: Any) -> Any:
    """Division; doubles follow IEEE 754 (celpy 0.5.0 makes 0.0/0.0 infinity)."""
    if isinstance(a, float) and isinstance(b, float) and b == 0.0:
        if a == 0.0 or math.isnan(a):
            return celtypes.DoubleType(math.nan)
        return celtypes.DoubleType(math.copysign(math.inf, a) * math.copysign(1.0, b))
    return operator.truediv(a, b)


def _valid_key(key: Any) -> bool:
    return isinstance(key, int | str) or (isinstance(key, float) and is_integral(key))


def _in(item: Any, container: Any) -> Any:
    if isinstance(item, CELEvalError):
        return item
    if isinstance(container, CELEvalError):
        return container
    if isinstance(container, list):
        return _TRUE if any(_equal(item, element) for element in container) else _FALSE
    if isinstance(container, dict) and not isinstance(container, MessageValue):
        if not _valid_key(item) and not isinstance(item, float):
            return CELEvalError(f"no such overload: {_tn(item)} in map")
        return _TRUE if _map_get(container, item)[0] else _FALSE
    return CELEvalError(f"no such overload: {_tn(item)} in {_tn(container)}")


def _short(value: Any) -> str:
    text = repr(str(value)) if isinstance(value, str) else str(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _index(container: Any, index: Any) -> Any:
    if isinstance(container, CELEvalError):
        return container
    if isinstance(index, CELEvalError):
        return index
    if isinstance(container, list):
        if (isinstance(index, int) and not isinstance(index, _BOOLS)) or (
            isinstance(index, float) and is_integral(index)
        ):
            position = int(index)
        elif isinstance(index, float):
            return CELEvalError(f"list index {index} is not a whole number")
        else:
            return CELEvalError(f"no such overload: list[{_tn(index)}]")
        if not 0 <= position < len(container):
            return CELEvalError(
                f"index {position} out of range for a list of size {len(container)}"
            )
        return list.__getitem__(container, position)
    if isinstance(container, MessageValue):
        return CELEvalError(
            f"no such overload: {container.type_name}[{_tn(index)}] (select fields with '.')"
        )
    if isinstance(container, dict):
        if not _valid_key(index):
            return CELEvalError(f"no such overload: map[{_tn(index)}]")
        found, value = _map_get(container, index)
        if found:
            return value
        return CELEvalError(f"no such key: {_short(index)}")
    return CELEvalError(f"no such overload: {_tn(container)}[{_tn(index)}]")


_DURATION = re.compile(r"([-+]?)((?:(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:ns|us|µs|ms|s|m|h))+)")
_DURATION_PART = re.compile(r"([0-9]+(?:\.[0-9]*)?|\.[0-9]+)(ns|us|µs|ms|s|m|h)")
_UNIT_NANOS = {
    "ns": 1,
    "us": 1_000,
    "µs": 1_000,
    "ms": 1_000_000,
    "s": 1_000_000_000,
    "m": 60_000_000_000,
    "h": 3_600_000_000_000,
}
_EPOCH = datetime.datetime(1970, 1, 1, tzinfo=datetime.UTC)
_MAX_DURATION_NANOS = 315_576_000_000 * 1_000_000_000 + 999_999_999


def _duration(value: Any) -> Any:
    """duration(): linear-time parsing (celpy 0.5.0's pattern is exponential on bad input)."""
    if isinstance(value, CELEvalError):
        return value
    if isinstance(value, datetime.timedelta):
        return celtypes.DurationType(value)
    if not isinstance(value, str):
        return CELEvalError(f"no such overload: duration({_tn(value)})")
    text = str(value)
    if len(text) > _MAX_TIME_TEXT:
        return CELEvalError(f"invalid duration: {len(text)} characters (limit {_MAX_TIME_TEXT})")
    if text in ("0", "+0", "-0"):
        nanos = 0
    else:
        match = _DURATION.fullmatch(text)
        if match is None:
            return CELEvalError(f"invalid duration {_short(text)}")
        total = decimal.Decimal(0)
        for number, unit in _DURATION_PART.findall(match.group(2)):
            total += decimal.Decimal(number) * _UNIT_NANOS[unit]
        nanos = int(-total if match.group(1) == "-" else total)
    if abs(nanos) > _MAX_DURATION_NANOS:
        return CELEvalError(f"duration out of range: {_short(text)}")
    micros = round(decimal.Decimal(nanos) / 1000)  # celpy keeps microseconds; round like it
    return celtypes.DurationType(datetime.timedelta(microseconds=micros))


def _timestamp(value: Any) -> Any:
    if isinstance(value, CELEvalError):
        return value
    if isinstance(value, str):
        if len(value) > _MAX_TIME_TEXT:
            limit = _MAX_TIME_TEXT
            return CELEvalError(f"invalid timestamp: {len(value)} characters (limit {limit})")
        return celtypes.TimestampType(value)
    if isinstance(value, datetime.datetime):
        return celtypes.TimestampType(value)
    if isinstance(value, int) and not isinstance(value, _BOOLS):
        try:
            moment = _EPOCH + datetime.timedelta(seconds=int(value))
        except OverflowError:
            return CELEvalError(f"timestamp out of range: {int(value)} seconds")
        return celtypes.TimestampType(moment)
    return CELEvalError(f"no such overload: timestamp({_tn(value)})")


_FUNCTIONS: dict[str, Callable[..., Any]] = {
    "_==_": _eq,
    "_!=_": _ne,
    "_<_": _ordering(operator.lt, "<"),
    "_<=_": _ordering(operator.le, "<="),
    "_>_": _ordering(operator.gt, ">"),
    "_>=_": _ordering(operator.ge, ">="),
    "_+_": _arithmetic(operator.add, "+"),
    "_-_": _arithmetic(operator.sub, "-"),
    "_*_": _arithmetic(operator.mul, "*"),
    "_/_": _arithmetic(_divide, "/"),
    "_%_": _arithmetic(operator.mod, "%"),
    "_in_": _in,
    "_[_]": _index,
    "duration": _duration,
    "timestamp": _timestamp,
}


def _get_milliseconds(value: Any, *args: Any) -> Any:
    """celpy 0.5.0 returns a duration's total milliseconds; CEL wants the 0-999 part."""
    if isinstance(value, datetime.timedelta):
        total = (value.days * 86_400 + value.seconds) * 1000 + value.microseconds // 1000
        part = abs(total) % 1000
        return celtypes.IntType(-part if total < 0 else part)
    return base_functions["getMilliseconds"](value, *args)


_FUNCTIONS["getMilliseconds"] = _get_milliseconds

# Wrapper literals: the class celpy maps the wrapper name to -> the value of an empty one.
_WRAPPER_CLASSES: dict[type, Any] = {
    celtypes.BoolType: _FALSE,
    celtypes.IntType: celtypes.IntType(0),
    celtypes.UintType: celtypes.UintType(0),
    celtypes.DoubleType: celtypes.DoubleType(0.0),
    celtypes.StringType: celtypes.StringType(""),
    celtypes.BytesType: celtypes.BytesType(b""),
}

_MACROS = {"has", "dyn"}
_QUANTIFIERS = frozenset({"all", "exists", "exists_one"})
_METHOD_MACROS = {"map": 2, "filter": 2, "all": 2, "exists": 2, "exists_one": 2, "reduce": 4}
_KNOWN_FUNCTIONS = frozenset(base_functions) | frozenset(_FUNCTIONS)

_SYMBOLS = {
    "relation_lt": ("_<_", "<"),
    "relation_le": ("_<=_", "<="),
    "relation_gt": ("_>_", ">"),
    "relation_ge": ("_>=_", ">="),
    "relation_eq": ("_==_", "=="),
    "relation_ne": ("_!=_", "!="),
    "relation_in": ("_in_", "in"),
    "addition_add": ("_+_", "+"),
    "addition_sub": ("_-_", "-"),
    "multiplication_mul": ("_*_", "*"),
    "multiplication_div": ("_/_", "/"),
    "multiplication_mod": ("_%_", "%"),
    "unary_not": ("!_", "!"),
    "unary_neg": ("-_", "-"),
}


# --------------------------------------------------------------------------- evaluation

_MISSING = object()
Tree = lark.Tree[Any]  # children are Trees or Tokens; accessed as Any below


class _Variables(NameContainer):
    """The blackboard as celpy's top name scope: read per name, on demand, never copied."""

    def __init__(self, variables: Mapping[str, Any], parent: NameContainer | None) -> None:
        dict.__init__(self)
        self.parent = parent
        self.variables = variables

    def lookup(self, name: str) -> Referent | None:
        try:
            value = self.variables[name]
        except KeyError:
            return None
        referent = Referent()
        referent._value = value
        referent._value_set = True
        dict.__setitem__(self, name, referent)  # this evaluation reads it once
        return referent

    def __missing__(self, name: str) -> Referent:  # celpy's own name search (containers)
        referent = self.lookup(name)
        if referent is None:
            raise KeyError(name)
        return referent

    def clone(self) -> _Variables:  # macros clone the scope to bind their variable
        copy = _Variables(self.variables, self.parent)
        for name, referent in self.items():
            dict.__setitem__(copy, name, referent.clone())
        return copy

    def __repr__(self) -> str:
        return "<blackboard>"


class _Locals(NameContainer):
    """A comprehension's variable, in front of the enclosing scopes."""

    def __repr__(self) -> str:
        return f"<locals {list(self)}>"


class _Evaluator(Evaluator):
    """celpy's evaluator with btexec's messages, message fields, short-circuits and speed."""

    def __init__(
        self,
        ast: Tree,
        activation: Activation,
        literals: dict[int, Any],
        budget: list[int] | None = None,
    ) -> None:
        self.ast = ast
        self.base_activation = activation
        self.activation = activation
        self.level = 0
        self.literals = literals
        self.budget = budget if budget is not None else [MAX_COMPREHENSION_STEPS]

    def sub_evaluator(self, ast: Tree) -> _Evaluator:
        return _Evaluator(ast, self.activation, self.literals, self.budget)

    def set_activation(self, values: Mapping[str, Any]) -> _Evaluator:
        """Binds a macro's variable in a new scope (celpy copies the whole scope instead).

        Every comprehension step passes here, so this is where the step budget is spent.
        """
        self.budget[0] -= 1
        if self.budget[0] < 0:
            raise CELEvalError(
                f"expression too costly: over {MAX_COMPREHENSION_STEPS} comprehension steps"
            )
        base = self.base_activation
        scope = _Locals(parent=base.identifiers)
        for name, value in values.items():
            referent = Referent()
            referent._value = value
            referent._value_set = True
            dict.__setitem__(scope, name, referent)
        activation = Activation.__new__(Activation)
        activation.identifiers = scope
        activation.functions = base.functions
        activation.package = base.package
        self.activation = activation
        return self

    # lark's dispatch, minus its visit_wrapper lookup and celpy's trace bookkeeping.
    def visit(self, tree: Tree) -> Any:
        return getattr(self, tree.data)(tree)

    _visit_tree = visit

    def visit_children(self, tree: Tree) -> list[Any]:
        return [getattr(self, c.data)(c) if isinstance(c, lark.Tree) else c for c in tree.children]

    def expr(self, tree: Tree) -> Any:
        children = tree.children
        if len(children) == 1:
            return self.visit(children[0])
        condition = self.visit(children[0])
        if isinstance(condition, CELEvalError):
            return condition
        if not isinstance(condition, celtypes.BoolType):
            return CELEvalError(
                f"no such overload: the condition of ?: is {_tn(condition)}, not bool", tree=tree
            )
        return self.visit(children[1] if condition else children[2])

    def conditionalor(self, tree: Tree) -> Any:
        children = tree.children
        if len(children) == 1:
            return self.visit(children[0])
        left = self.visit(children[0])
        if isinstance(left, celtypes.BoolType) and left:
            return left
        right = self.visit(children[1])
        try:
            return celtypes.logical_or(left, right)
        except TypeError:
            return CELEvalError(f"no such overload: {_tn(left)} || {_tn(right)}", tree=tree)

    def conditionaland(self, tree: Tree) -> Any:
        children = tree.children
        if len(children) == 1:
            return self.visit(children[0])
        left = self.visit(children[0])
        if isinstance(left, celtypes.BoolType) and not left:
            return left
        right = self.visit(children[1])
        try:
            return celtypes.logical_and(left, right)
        except TypeError:
            return CELEvalError(f"no such overload: {_tn(left)} && {_tn(right)}", tree=tree)

    def _binary(self, tree: Tree) -> Any:
        children = tree.children
        if len(children) == 1:
            return self.visit(children[0])
        op_tree, right_tree = children
        left = self.visit(op_tree.children[0])
        right = self.visit(right_tree)
        name, symbol = _SYMBOLS[op_tree.data]
        try:
            return self.activation.functions[name](left, right)
        except TypeError as ex:
            return CELEvalError(
                f"no such overload: {_tn(left)} {symbol} {_tn(right)}", type(ex), ex.args, tree=tree
            )
        except ZeroDivisionError as ex:
            return CELEvalError("division by zero", type(ex), ex.args, tree=tree)
        except (ValueError, OverflowError) as ex:
            return CELEvalError(
                f"overflow: {_tn(left)} {symbol} {_tn(right)} is out of range",
                type(ex),
                ex.args,
                tree=tree,
            )

    relation = _binary
    addition = _binary
    multiplication = _binary

    def unary(self, tree: Tree) -> Any:
        children = tree.children
        if len(children) == 1:
            return self.visit(children[0])
        op_tree, right_tree = children
        right = self.visit(right_tree)
        if isinstance(right, CELEvalError):
            return right
        name, symbol = _SYMBOLS[op_tree.data]
        try:
            return self.activation.functions[name](right)
        except TypeError as ex:
            return CELEvalError(f"no such overload: {symbol}{_tn(right)}", type(ex), ex.args)
        except (ValueError, OverflowError) as ex:
            return CELEvalError(f"overflow: {symbol}{_tn(right)}", type(ex), ex.args)

    def member(self, tree: Tree) -> Any:
        return self.visit(tree.children[0])

    def member_dot(self, tree: Tree) -> Any:
        member_tree, name_token = cast(list[Any], tree.children)
        member = self.visit(member_tree)
        name = name_token.value
        if isinstance(member, MessageValue):
            try:
                return dict.__getitem__(member, name)
            except KeyError:
                pass
            try:
                return field_default(member.descriptor, name)
            except KeyError:
                return CELEvalError(f"no such field {name!r} on {member.type_name}", tree=tree)
        if isinstance(member, celtypes.MessageType):
            try:
                return dict.__getitem__(member, name)
            except KeyError:
                return CELEvalError(f"no such field {name!r}", tree=tree)
        if isinstance(member, CELEvalError):
            return member
        if isinstance(member, NameContainer):
            if name in member:
                return member[name].value
            return CELEvalError(f"unknown name {name!r}", tree=tree)
        if isinstance(member, dict):
            try:
                return dict.__getitem__(member, name)
            except KeyError:
                return CELEvalError(f"no such key {name!r} in map", tree=tree)
        return CELEvalError(f"{_tn(member)} has no fields (selecting {name!r})", tree=tree)

    def member_dot_arg(self, tree: Tree) -> Any:
        """all/exists/exists_one with CEL's error rules and short-circuits; the rest: celpy."""
        children: Any = tree.children
        name = children[1].value
        if name in _QUANTIFIERS and len(children) == 3 and len(children[2].children) == 2:
            variable, body = children[2].children
            variable = _unwrap(variable)
            if variable.data == "primary" and variable.children[0].data == "ident":
                return self._quantify(name, children[0], variable.children[0].children[0], body)
        return super().member_dot_arg(tree)

    def _quantify(self, name: str, target_tree: Tree, variable: Any, body: Tree) -> Any:
        target = self.visit(target_tree)
        if isinstance(target, CELEvalError):
            return target
        if not isinstance(target, list | dict) or isinstance(target, MessageValue):
            return CELEvalError(f"no such overload: {_tn(target)}.{name}()", token=variable)
        nested = self.sub_evaluator(body)
        error: CELEvalError | None = None
        count = 0
        for item in list(target):
            nested.set_activation({variable.value: item})
            value = nested.visit(body)
            if isinstance(value, CELEvalError):
                error = error or value
                continue
            if not isinstance(value, celtypes.BoolType):
                error = error or CELEvalError(
                    f"no such overload: the predicate of {name}() is {_tn(value)}, not bool"
                )
                continue
            if name == "exists" and value:
                return _TRUE
            if name == "all" and not value:
                return _FALSE
            count += bool(value)
        if error is not None:
            return error
        if name == "exists_one":
            return _TRUE if count == 1 else _FALSE
        return _TRUE if name == "all" else _FALSE

    def member_index(self, tree: Tree) -> Any:
        member_tree, index_tree = tree.children
        member = self.visit(member_tree)
        index = self.visit(index_tree)
        try:
            return self.activation.functions["_[_]"](member, index)
        except (TypeError, KeyError, IndexError) as ex:
            return CELEvalError(f"no such overload: {_tn(member)}[{_tn(index)}]", type(ex))

    def primary(self, tree: Tree) -> Any:
        child = tree.children[0]
        kind = child.data
        if kind == "ident":
            return self._ident(child.children[0], tree)
        if kind == "literal":
            return self.literal(child)
        if kind == "paren_expr":
            return self.visit(child.children[0])
        if kind == "dot_ident":
            return self._root_ident(child.children[0], tree)
        return super().primary(tree)

    def _ident(self, token: Any, tree: Tree) -> Any:
        name = token.value
        activation = self.activation
        if activation.package is None:
            scope: NameContainer | None = activation.identifiers
            while scope is not None:
                referent = dict.get(scope, name)
                if referent is None and type(scope) is _Variables:
                    referent = scope.lookup(name)
                if referent is not None:
                    return referent.value
                scope = scope.parent
            function = activation.functions.get(name)
            if function is not None:
                return function
        else:
            scope = activation.identifiers
            while isinstance(scope, _Locals):  # comprehension variables shadow the container
                referent = dict.get(scope, name)
                if referent is not None:
                    return referent.value
                scope = scope.parent
            try:
                return activation.resolve_variable(name)
            except KeyError:
                pass
        return CELEvalError(f"unknown blackboard key {name!r}", KeyError, (name,), tree=tree)

    def _root_ident(self, token: Any, tree: Tree) -> Any:
        """``.name``: the root scope only (no container, no comprehension variables)."""
        name = token.value
        scope: Any = self.activation.identifiers
        while isinstance(scope, _Locals):
            scope = scope.parent
        try:
            return scope.resolve_name(None, name).value
        except KeyError:
            function = self.activation.functions.get(name)
            if function is not None:
                return function
        return CELEvalError(f"unknown blackboard key {name!r}", KeyError, (name,), tree=tree)

    def member_object(self, tree: Tree) -> Any:
        """``google.protobuf.Int64Value{value: 1}`` and co. are their primitive in CEL."""
        if len(tree.children) == 2:
            kind = self.visit(tree.children[0])
            primitive = _WRAPPER_CLASSES.get(kind) if isinstance(kind, type) else None
            if primitive is not None:
                fields = self.visit(tree.children[1])
                if isinstance(fields, CELEvalError):
                    return fields
                value = dict.get(fields, "value", _MISSING)
                if isinstance(value, CELEvalError):
                    return value
                if value is _MISSING:
                    return primitive
                try:
                    return kind(value)
                except (TypeError, ValueError) as ex:
                    return CELEvalError(
                        f"no such overload: {kind.__name__}({_tn(value)})", type(ex)
                    )
        elif len(tree.children) == 1:
            kind = self.visit(tree.children[0])
            if isinstance(kind, type) and kind in _WRAPPER_CLASSES:
                return _WRAPPER_CLASSES[kind]
        return super().member_object(tree)

    def literal(self, tree: Tree) -> Any:
        value = self.literals.get(id(tree), _MISSING)
        if value is _MISSING:
            return super().literal(tree)
        return value

    def macro_has_eval(self, exprlist: Tree) -> Any:
        target = _unwrap(exprlist.children[0]) if exprlist.children else None
        if isinstance(target, lark.Tree) and target.data == "member_dot":
            member_tree, name_token = cast(list[Any], target.children)
            member = self.visit(member_tree)
            name = name_token.value
            if isinstance(member, MessageValue):
                if dict.__contains__(member, name):
                    return _TRUE
                if has_field(member.descriptor, name):
                    return _FALSE
                return CELEvalError(f"no such field {name!r} on {member.type_name}")
            if isinstance(member, celtypes.MapType):
                return _TRUE if dict.__contains__(member, name) else _FALSE
        return super().macro_has_eval(exprlist)

    def _call(self, function: Callable[..., Any], name: str, args: list[Any], token: Any) -> Any:
        for arg in args:
            if isinstance(arg, CELEvalError):
                return arg
        try:
            return function(*args)
        except (TypeError, AttributeError) as ex:
            types = ", ".join(_tn(a) for a in args)
            return CELEvalError(f"no such overload: {name}({types})", type(ex), token=token)
        except (ValueError, ArithmeticError, KeyError, IndexError) as ex:
            detail = str(ex.args[0]) if ex.args else type(ex).__name__
            return CELEvalError(f"{name}(): {detail[:120]}", type(ex), token=token)

    def function_eval(self, name_token: Any, exprlist: Any = None) -> Any:
        name = name_token.value
        function = self.activation.functions.get(name)
        if function is None:
            return CELEvalError(f"unknown function {name!r}", KeyError, (name,), token=name_token)
        if isinstance(exprlist, CELEvalError):
            return exprlist
        return self._call(function, name, list(exprlist or []), name_token)

    def method_eval(self, object: Any, method_ident: Any, exprlist: Any = None) -> Any:
        name = method_ident.value
        function = self.activation.functions.get(name)
        if function is None:
            return CELEvalError(f"unknown function {name!r}", KeyError, (name,), token=method_ident)
        if isinstance(exprlist, CELEvalError):
            return exprlist
        return self._call(function, name, [object, *(exprlist or [])], method_ident)


class _Runner(celpy.InterpretedRunner):
    """celpy's interpreted runner, with the name scopes built once and variables read lazily."""

    def __init__(self, environment: celpy.Environment, ast: Tree, literals: dict[int, Any]) -> None:
        super().__init__(environment, ast, _FUNCTIONS)
        base = self.new_activation()  # loads the environment's type annotations, once
        self.annotations = base.identifiers
        self.function_map = base.functions
        self.package = environment.package
        self.literals = literals

    def evaluate(self, context: Mapping[str, Any]) -> Any:
        activation = Activation.__new__(Activation)
        variables = _Variables(context, self.annotations)
        if type(context) is dict and any("." in name for name in context):
            # celpy's qualified names ("a.b.c": value) need its nested scopes; blackboard
            # keys are plain identifiers, so only plain dicts are looked at.
            variables.load_values({k: v for k, v in context.items() if "." in k})
        activation.identifiers = variables
        activation.functions = self.function_map
        activation.package = self.package
        return _Evaluator(self.ast, activation, self.literals).evaluate()


# --------------------------------------------------------------------------- compiling

_PASS_THROUGH = frozenset(
    {"expr", "conditionalor", "conditionaland", "relation", "addition", "multiplication"}
    | {"unary", "member"}
)
# Parents whose celpy code looks at the exact shape of their children.
_KEEP_CHILDREN = frozenset({"fieldinits", "member_object"})


def _unwrap(node: Any) -> Any:
    while (
        isinstance(node, lark.Tree)
        and node.data in _PASS_THROUGH
        and len(node.children) == 1
        and isinstance(node.children[0], lark.Tree)
    ):
        node = node.children[0]
    return node


def _depth(root: Tree) -> int:
    deepest = 0
    stack: list[tuple[Tree, int]] = [(root, 1)]
    while stack:
        node, depth = stack.pop()
        deepest = max(deepest, depth)
        stack.extend((c, depth + 1) for c in node.children if isinstance(c, lark.Tree))
    return deepest


def _compact(root: Tree) -> Tree:
    """Drops single-child pass-through nodes (expr -> conditionalor -> ... -> member)."""
    for node in list(root.iter_subtrees()):
        node.data = str(node.data)  # a plain str: lark's Token compares slowly
        if node.data in _KEEP_CHILDREN:
            continue
        node.children = [_unwrap(c) for c in node.children]
    unwrapped = _unwrap(root)
    return unwrapped if isinstance(unwrapped, lark.Tree) else root


def _where(token: Any) -> str:
    line, column = getattr(token, "line", None), getattr(token, "column", None)
    return f" at line {line}, column {column}" if line and column else ""


def _check(root: Tree) -> None:
    """Static checks celpy leaves to run time: function names, macro shapes."""
    for node in root.iter_subtrees():
        if node.data in ("ident_arg", "dot_ident_arg"):
            token: Any = node.children[0]
            name = token.value
            if name == "has":
                args = node.children[1].children if len(node.children) > 1 else []
                if len(args) != 1 or getattr(_unwrap(args[0]), "data", None) != "member_dot":
                    raise CelCompileError(
                        f"has() takes one field selection such as has(msg.field){_where(token)}"
                    )
            elif name not in _MACROS and name not in _KNOWN_FUNCTIONS:
                raise CelCompileError(f"unknown function {name!r}{_where(token)}")
        elif node.data == "member_dot_arg":
            token = node.children[1]
            name = token.value
            args = node.children[2].children if len(node.children) > 2 else []
            if name in _METHOD_MACROS:
                wanted = _METHOD_MACROS[name]
                if len(args) != wanted:
                    raise CelCompileError(
                        f"{name}() takes {wanted} arguments, got {len(args)}{_where(token)}"
                        + (
                            " (two-variable comprehensions are not supported)"
                            if name in ("all", "exists", "exists_one") and len(args) == 3
                            else ""
                        )
                    )
                variable = _unwrap(args[0])
                if not (
                    isinstance(variable, lark.Tree)
                    and variable.data == "primary"
                    and variable.children[0].data == "ident"
                ):
                    raise CelCompileError(
                        f"the first argument of {name}() must be a variable name{_where(token)}"
                    )
            elif name not in _KNOWN_FUNCTIONS and name != "min":
                raise CelCompileError(f"unknown function {name!r}{_where(token)}")


_ESCAPE = re.compile(
    r"""\\(?:([abfnrtv\\?"'`])|[xX]([0-9a-fA-F]{2})|u([0-9a-fA-F]{4})|U([0-9a-fA-F]{8})"""
    r"|([0-3][0-7]{2}))"
)
_SIMPLE_ESCAPES = {
    "a": "\a",
    "b": "\b",
    "f": "\f",
    "n": "\n",
    "r": "\r",
    "t": "\t",
    "v": "\v",
    "\\": "\\",
    "?": "?",
    '"': '"',
    "'": "'",
    "`": "`",
}


def _decode_text(text: str) -> Any:
    """A CEL string or bytes literal (celpy 0.5.0 drops newlines in ''''''' strings and misses
    \\X, \\? and \\` escapes)."""
    start = 0
    is_bytes = raw = False
    while text[start] in "bBrR":
        is_bytes = is_bytes or text[start] in "bB"
        raw = raw or text[start] in "rR"
        start += 1
    quote = 3 if text[start : start + 3] in ('"""', "'''") else 1
    body = text[start + quote : len(text) - quote]
    if raw:
        return celtypes.BytesType(body.encode()) if is_bytes else celtypes.StringType(body)
    pieces: list[str] = []
    data = bytearray()
    position = 0
    while True:
        slash = body.find("\\", position)
        plain = body[position:] if slash < 0 else body[position:slash]
        if is_bytes:
            data += plain.encode()
        else:
            pieces.append(plain)
        if slash < 0:
            break
        match = _ESCAPE.match(body, slash)
        if match is None:
            raise ValueError(f"invalid escape {body[slash : slash + 2]!r}")
        simple, hex2, hex4, hex8, octal = match.groups()
        if simple:
            code = ord(_SIMPLE_ESCAPES[simple])
        elif hex2 or octal:
            code = int(hex2, 16) if hex2 else int(octal, 8)
        else:
            if is_bytes:
                raise ValueError("\\u and \\U escapes are not allowed in bytes")
            code = int(hex4 or hex8, 16)
            if 0xD800 <= code <= 0xDFFF or code > 0x10FFFF:
                raise ValueError(f"invalid code point {match.group()!r}")
        if is_bytes:
            if simple:
                data += chr(code).encode()
            else:
                data.append(code)
        else:
            pieces.append(chr(code))
        position = match.end()
    return celtypes.BytesType(bytes(data)) if is_bytes else celtypes.StringType("".join(pieces))


_TEXT_LITERALS = frozenset({"STRING_LIT", "MLSTRING_LIT", "BYTES_LIT"})


def _literals(root: Tree) -> dict[int, Any]:
    """Pre-builds every literal (celpy re-parses '0.75' on every evaluation otherwise)."""
    maker = _Evaluator(root, Activation.__new__(Activation), {})
    values: dict[int, Any] = {}
    for node in root.iter_subtrees():
        if node.data == "literal":
            token: Any = node.children[0]
            if token.type in _TEXT_LITERALS:
                try:
                    values[id(node)] = _decode_text(token.value)
                except ValueError as ex:
                    raise CelCompileError(f"invalid literal{_where(token)}: {ex}") from None
                continue
            value = Evaluator.literal(maker, node)
            if isinstance(value, CELEvalError):
                token = node.children[0]
                raise CelCompileError(
                    f"invalid literal {str(token)[:40]!r}{_where(token)}: {value.args[0]}"
                )
            values[id(node)] = value
    return values


_LOCK = threading.Lock()
_ENVIRONMENTS: dict[str | None, celpy.Environment] = {}


def _environment(container: str | None) -> celpy.Environment:
    environment = _ENVIRONMENTS.get(container)
    if environment is None:
        limit = sys.getrecursionlimit()
        environment = celpy.Environment(
            package=container,
            annotations={
                "google.protobuf.Timestamp": celtypes.TimestampType,
                "google.protobuf.Duration": celtypes.DurationType,
            },
        )
        sys.setrecursionlimit(max(limit, sys.getrecursionlimit()))
        _ENVIRONMENTS[container] = environment
    return environment


def _syntax_message(error: CELParseError) -> str:
    cause = error.__context__
    detail = "invalid syntax"
    if isinstance(cause, lark.exceptions.UnexpectedToken):
        token = cause.token
        if token.type == "$END":
            detail = "unexpected end of expression"
        else:
            detail = f"unexpected {str(token)[:40]!r}"
    elif isinstance(cause, lark.exceptions.UnexpectedCharacters):
        detail = f"unexpected character {cause.char!r}"
    elif error.args and isinstance(error.args[0], str) and error.line is None:
        detail = error.args[0].splitlines()[0][:120]
    if error.line is not None and error.column is not None:
        return f"syntax error at line {error.line}, column {error.column}: {detail}"
    return f"syntax error: {detail}"


_IDENTIFIER = re.compile(r"[_a-zA-Z][_a-zA-Z0-9]*")
_RESERVED = frozenset(
    [
        "true",
        "false",
        "null",
        "in",
        "as",
        "break",
        "const",
        "continue",
        "else",
        "for",
        "function",
        "if",
        "import",
        "let",
        "loop",
        "package",
        "namespace",
        "return",
        "var",
        "void",
        "while",
    ]
)


def compile_expression(
    text: str, *, container: str | None = None, check: bool = True
) -> Expression:
    """Compiles CEL ``text``; raises :class:`CelCompileError` with the position of the problem.

    ``check`` runs btexec's static checks (what a type checker would reject: unknown
    functions, has() without a field selection, malformed macros). ``check=False`` leaves
    them to run time, as unchecked CEL does (conformance tests marked ``disable_check``).
    ``container`` is CEL's namespace for name resolution (btexec conditions do not use it).
    """
    if not isinstance(text, str):
        raise CelCompileError(f"an expression must be a string, not {type(text).__name__}")
    if len(text) > MAX_EXPRESSION_LENGTH:
        raise CelCompileError(
            f"expression is {len(text)} characters long; the limit is {MAX_EXPRESSION_LENGTH}"
        )
    stripped = text.strip()
    if not stripped:
        raise CelCompileError("expression is empty", text)
    if container is None and stripped in ("true", "false"):
        return _Constant(text, stripped == "true")
    with _LOCK:
        environment = _environment(container)
        try:
            ast = environment.compile(text)
        except CELParseError as ex:
            raise CelCompileError(_syntax_message(ex), text) from None
        except (lark.exceptions.LarkError, RecursionError) as ex:
            raise CelCompileError(f"syntax error: {str(ex)[:120]}", text) from None
    try:
        ast = _compact(ast)
        compacted = _depth(ast)
        if compacted > MAX_NESTING_DEPTH:
            raise CelCompileError(
                f"expression nests too deeply ({compacted} levels, limit {MAX_NESTING_DEPTH})"
            )
        if check:
            _check(ast)
        literals = _literals(ast)
    except CelCompileError as ex:
        raise CelCompileError(ex.message, text) from None
    runner = _Runner(environment, ast, literals)
    compiled = _Compiled(text, runner)
    if container is None and _IDENTIFIER.fullmatch(stripped) and stripped not in _RESERVED:
        return _Key(text, stripped, compiled)
    return compiled


# --------------------------------------------------------------------------- expressions


def _quote(text: str) -> str:
    text = " ".join(text.split())
    return repr(text if len(text) <= 60 else text[:57] + "...")


_UNDECLARED = re.compile(r"undeclared reference to '([^']*)'")


def _missing_key(error: CELEvalError) -> str | None:
    """The key named by an "unknown blackboard key" error, else None."""
    args = error.args
    if len(args) > 2 and args[1] is KeyError and isinstance(args[2], tuple) and args[2]:
        message = args[0] if isinstance(args[0], str) else ""
        if message.startswith("unknown blackboard key"):
            return str(args[2][0])
    return None


def _error_message(error: CELEvalError) -> str:
    message = error.args[0] if error.args and isinstance(error.args[0], str) else "error"
    undeclared = _UNDECLARED.match(message)
    if undeclared:
        return f"unknown name {undeclared.group(1)!r}"
    if message == "no such overload" and len(error.args) > 2 and error.args[2]:
        detail = error.args[2][0] if isinstance(error.args[2], tuple) else error.args[2]
        message = f"no such overload: {str(detail)[:120]}"
    return message if len(message) <= 300 else message[:297] + "..."


class _Compiled:
    """An expression evaluated by celpy's interpreter."""

    __slots__ = ("runner", "text")

    def __init__(self, text: str, runner: _Runner) -> None:
        self.text = text
        self.runner = runner

    def __repr__(self) -> str:
        return f"Expression({self.text!r})"

    def evaluate(self, variables: Mapping[str, Any]) -> Any:
        try:
            return self.runner.evaluate(variables)
        except CELEvalError as ex:
            missing = _missing_key(ex)
            if missing is not None:
                raise UnknownKeyError(missing, self.text) from None
            raise CelEvaluationError(_error_message(ex), self.text) from None
        except RecursionError:
            raise CelEvaluationError("expression nests too deeply to evaluate", self.text) from None
        except CelError:
            raise
        except ConversionError as ex:  # a blackboard value that cannot be read (an Any ...)
            raise CelEvaluationError(str(ex), self.text) from None
        except Exception as ex:  # a celpy bug (e.g. a Python error inside a macro)
            detail = f"{type(ex).__name__}: {ex}"
            raise CelEvaluationError(f"evaluation failed: {detail[:200]}", self.text) from None

    def evaluate_bool(self, variables: Mapping[str, Any]) -> bool:
        value = self.evaluate(variables)
        if isinstance(value, _BOOLS):
            return bool(value)
        raise CelEvaluationError(
            f"expression {_quote(self.text)} is {cel_type_name(value)}, not bool", self.text
        )


class _Constant:
    """``true`` or ``false``: no engine needed."""

    __slots__ = ("text", "value")

    def __init__(self, text: str, value: bool) -> None:
        self.text = text
        self.value = value

    def __repr__(self) -> str:
        return f"Expression({self.text!r})"

    def evaluate(self, variables: Mapping[str, Any]) -> Any:
        return _TRUE if self.value else _FALSE

    def evaluate_bool(self, variables: Mapping[str, Any]) -> bool:
        return self.value


class _Key:
    """A bare blackboard key: read directly; celpy only when the key is missing."""

    __slots__ = ("compiled", "name", "text")

    def __init__(self, text: str, name: str, compiled: _Compiled) -> None:
        self.text = text
        self.name = name
        self.compiled = compiled

    def __repr__(self) -> str:
        return f"Expression({self.text!r})"

    def evaluate(self, variables: Mapping[str, Any]) -> Any:
        try:
            return variables[self.name]
        except KeyError:
            return self.compiled.evaluate(variables)  # a type name, or the proper error

    def evaluate_bool(self, variables: Mapping[str, Any]) -> bool:
        try:
            value = variables[self.name]
        except KeyError:
            return self.compiled.evaluate_bool(variables)
        if isinstance(value, _BOOLS):
            return bool(value)
        raise CelEvaluationError(
            f"expression {_quote(self.text)} is {cel_type_name(value)}, not bool", self.text
        )

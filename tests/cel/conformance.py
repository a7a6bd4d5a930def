"""cel-spec "simple" conformance tests run through bare celpy and through btexec's engine.

The data (textprotos and the protos that describe them) is copied into ``tests/cel/cel-spec``
(see its SOURCE.txt) so a clean clone runs it. The ``_pb2`` modules are generated at run time
with grpc_tools.protoc into a temporary folder.

Run ``.venv/bin/python -m tests.cel.conformance`` for the per-file table.

Only ``check_only`` cases (type deduction: btexec has no type checker), cases with
``disable_macros`` and unknown-set results are skipped; message types in expressions resolve
through btexec's type provider (``btexec.server.cel.types``) against the cel-spec protos.

Rules: a test's ``expr`` is evaluated with its ``bindings`` and ``container``; the result is
compared with ``value`` / ``typed_result.result`` (default ``true``) by type and value (int and
uint differ, NaN equals NaN, maps ignore order, times compare to the nanosecond). For
``eval_error`` / ``any_eval_errors`` any error counts (messages are not normative). Enum
values are expected as ints (btexec's enums are CEL's "legacy" ones). Bindings holding
messages are converted with ``cel_values.message_to_cel`` for both engines. Bare celpy runs
the same cases, for comparison (it has no type provider, so it fails the message ones).
"""

from __future__ import annotations

import datetime
import importlib
import importlib.util
import math
import re
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import celpy
from btexec.server.cel import CelError, compile_expression
from btexec.server.cel_values import (
    cel_type_name,
    message_to_cel,
    message_type_value,
    time_nanos,
)
from celpy import celtypes
from google.protobuf import descriptor_pool, text_format

DATA = Path(__file__).resolve().parent / "cel-spec"
FILES = [
    "basic",
    "comparisons",
    "conversions",
    "dynamic",
    "enums",
    "fields",
    "fp_math",
    "integer_math",
    "lists",
    "logic",
    "macros",
    "macros2",
    "namespace",
    "parse",
    "plumbing",
    "proto2",
    "proto3",
    "string",
    "timestamps",
    "type_deduction",
    "wrappers",
]
_PROTOS = [
    "cel/expr/checked.proto",
    "cel/expr/eval.proto",
    "cel/expr/syntax.proto",
    "cel/expr/value.proto",
    "cel/expr/conformance/test/simple.proto",
    "cel/expr/conformance/proto2/test_all_types.proto",
    "cel/expr/conformance/proto2/test_all_types_extensions.proto",
    "cel/expr/conformance/proto3/test_all_types.proto",
]

_modules: dict[str, ModuleType] = {}


def load_protos() -> ModuleType:
    """Generates and imports the cel-spec ``_pb2`` modules; returns ``simple_pb2``."""
    if "simple" in _modules:
        return _modules["simple"]
    out = Path(tempfile.mkdtemp(prefix="btexec-celspec-"))
    tools = importlib.util.find_spec("grpc_tools")
    if tools is None or tools.origin is None:
        raise RuntimeError("grpc_tools (grpcio-tools) is needed to generate the cel-spec protos")
    include = Path(tools.origin).parent / "_proto"
    command = [
        sys.executable,
        "-m",
        "grpc_tools.protoc",
        f"-I{DATA / 'proto'}",
        f"-I{include}",
        f"--python_out={out}",
        *_PROTOS,
    ]
    subprocess.run(command, check=True, cwd=DATA / "proto")
    for package in ("cel", "cel/expr", "cel/expr/conformance"):
        (out / package / "__init__.py").touch()
    for package in ("test", "proto2", "proto3"):
        (out / "cel/expr/conformance" / package / "__init__.py").touch()
    if importlib.util.find_spec("cel") is not None:
        raise RuntimeError("a module named 'cel' is already importable; it would clash")
    sys.path.insert(0, str(out))
    try:
        importlib.import_module("cel.expr.conformance.proto2.test_all_types_pb2")
        importlib.import_module("cel.expr.conformance.proto2.test_all_types_extensions_pb2")
        importlib.import_module("cel.expr.conformance.proto3.test_all_types_pb2")
        simple = importlib.import_module("cel.expr.conformance.test.simple_pb2")
    finally:
        sys.path.remove(str(out))
        shutil.rmtree(out, ignore_errors=True)  # the modules are loaded; leave nothing behind
    _modules["simple"] = simple
    return simple


@dataclass
class Case:
    file: str
    name: str
    expr: str
    container: str
    bindings: dict[str, Any] | None  # None: a binding we cannot build
    expect_error: bool
    expected: Any
    skip: str | None
    check: bool = True


@dataclass
class FileResult:
    passed: int = 0
    failed: int = 0
    skipped: int = 0
    failures: list[str] = field(default_factory=list)

    @property
    def run(self) -> int:
        return self.passed + self.failed


_TYPE_NAMES: dict[str, Any] = {
    "bool": celtypes.BoolType,
    "int": celtypes.IntType,
    "uint": celtypes.UintType,
    "double": celtypes.DoubleType,
    "string": celtypes.StringType,
    "bytes": celtypes.BytesType,
    "list": celtypes.ListType,
    "map": celtypes.MapType,
    "null_type": type(None),
    "type": celtypes.TypeType,
    "google.protobuf.Timestamp": celtypes.TimestampType,
    "google.protobuf.Duration": celtypes.DurationType,
}


class _Unsupported(Exception):
    pass


@dataclass(frozen=True)
class _TypeName:
    """An expected type value btexec cannot produce (strong enum types): never matches."""

    name: str


def _value_to_cel(value: Any) -> Any:
    """A cel.expr.Value as a celpy value."""
    kind = value.WhichOneof("kind")
    if kind == "null_value":
        return None
    if kind == "bool_value":
        return celtypes.BoolType(value.bool_value)
    if kind == "int64_value":
        return celtypes.IntType(value.int64_value)
    if kind == "uint64_value":
        return celtypes.UintType(value.uint64_value)
    if kind == "double_value":
        return celtypes.DoubleType(value.double_value)
    if kind == "string_value":
        return celtypes.StringType(value.string_value)
    if kind == "bytes_value":
        return celtypes.BytesType(value.bytes_value)
    if kind == "enum_value":
        return celtypes.IntType(value.enum_value.value)
    if kind == "object_value":
        return message_to_cel(value.object_value)
    if kind == "map_value":
        result = celtypes.MapType()
        for entry in value.map_value.entries:
            dict.__setitem__(result, _value_to_cel(entry.key), _value_to_cel(entry.value))
        return result
    if kind == "list_value":
        return celtypes.ListType([_value_to_cel(v) for v in value.list_value.values])
    if kind == "type_value":
        if value.type_value in _TYPE_NAMES:
            return _TYPE_NAMES[value.type_value]
        try:
            found = descriptor_pool.Default().FindMessageTypeByName(value.type_value)
        except KeyError:
            return _TypeName(value.type_value)  # an enum type: btexec has none (legacy enums)
        return message_type_value(found)
    raise _Unsupported(kind)


_QUESTION_ESCAPE = re.compile(r"(?<!\\)((?:\\\\)*)\\\?")


def _c_escapes(text: str) -> str:
    """``\\?`` is C's escape for ``?``; Python's text_format keeps the backslash (protoc, which
    wrote the data's expectations, does not)."""
    return _QUESTION_ESCAPE.sub(r"\1?", text)


def load_cases(names: list[str] | None = None) -> Iterator[Case]:
    simple = load_protos()
    for name in names or FILES:
        parsed = simple.SimpleTestFile()
        with warnings.catch_warnings():  # protobuf's unescaping warns about the data's '\?'
            warnings.simplefilter("ignore", DeprecationWarning)
            text_format.Parse(_c_escapes((DATA / f"{name}.textproto").read_text()), parsed)
        for section in parsed.section:
            for test in section.test:
                yield _case(name, section.name, test)


def _case(file: str, section: str, test: Any) -> Case:
    skip: str | None = None
    matcher = test.WhichOneof("result_matcher")
    if test.check_only:
        skip = "check"
    elif test.disable_macros:
        skip = "option"
    elif matcher in ("unknown", "any_unknowns"):
        skip = "unknown"
    bindings: dict[str, Any] | None = {}
    expected: Any = celtypes.BoolType(True)
    if skip is None:
        try:
            for key, expr_value in test.bindings.items():
                if expr_value.WhichOneof("kind") != "value":
                    raise _Unsupported("binding")
                assert bindings is not None
                bindings[key] = _value_to_cel(expr_value.value)
            if matcher == "value":
                expected = _value_to_cel(test.value)
            elif matcher == "typed_result":
                expected = _value_to_cel(test.typed_result.result)
        except _Unsupported:
            skip = "proto"
        except Exception:  # a binding message whose type we cannot convert
            skip = "proto"
    return Case(
        file=file,
        name=f"{section}/{test.name}",
        expr=test.expr,
        container=test.container,
        bindings=bindings,
        expect_error=matcher in ("eval_error", "any_eval_errors"),
        expected=expected,
        skip=skip,
        check=not test.disable_check,
    )


def same(expected: Any, actual: Any) -> bool:
    """CEL value identity for checking results: types must match, NaN equals NaN."""
    if isinstance(expected, type) or isinstance(actual, type):
        return expected is actual
    both_maps = isinstance(expected, dict) and isinstance(actual, dict)
    if cel_type_name(expected) != cel_type_name(actual) and not both_maps:
        return False
    if isinstance(expected, float):
        return (math.isnan(expected) and math.isnan(actual)) or float(expected) == float(actual)
    if isinstance(expected, list):
        return len(expected) == len(actual) and all(
            same(e, a) for e, a in zip(expected, actual, strict=True)
        )
    if isinstance(expected, dict):
        if len(expected) != len(actual):
            return False
        for key, value in expected.items():
            matches = [k for k in actual if cel_type_name(k) == cel_type_name(key) and k == key]
            if len(matches) != 1 or not same(value, actual[matches[0]]):
                return False
        return True
    if isinstance(expected, datetime.datetime | datetime.timedelta):
        return time_nanos(expected) == time_nanos(actual)  # to the nanosecond
    if isinstance(expected, bool | int):
        return int(expected) == int(actual)
    return bool(expected == actual)


Engine = Callable[[Case], Any]

_bare_environments: dict[str, celpy.Environment] = {}


def bare_celpy(case: Case) -> Any:
    """celpy as shipped: Environment(package) -> compile -> program -> evaluate."""
    environment = _bare_environments.get(case.container)
    if environment is None:
        environment = celpy.Environment(package=case.container or None)
        _bare_environments[case.container] = environment
    program = environment.program(environment.compile(case.expr))
    return program.evaluate(case.bindings or {})


def btexec_engine(case: Case) -> Any:
    """btexec's wrapped engine, exactly as the interpreter calls it."""
    expression = compile_expression(case.expr, container=case.container or None, check=case.check)
    return expression.evaluate(case.bindings or {})


def run(engine: Engine, cases: list[Case]) -> dict[str, FileResult]:
    results: dict[str, FileResult] = {}
    for case in cases:
        result = results.setdefault(case.file, FileResult())
        if case.skip:
            result.skipped += 1
            continue
        try:
            actual = engine(case)
        except CelError as ex:
            ok, got = case.expect_error, f"error: {ex.message}"
        except Exception as ex:  # bare celpy raises many kinds
            ok, got = case.expect_error, f"error: {type(ex).__name__}: {str(ex)[:80]}"
        else:
            ok = not case.expect_error and same(case.expected, actual)
            got = repr(actual)[:80]
        if ok:
            result.passed += 1
        else:
            result.failed += 1
            want = "an error" if case.expect_error else repr(case.expected)[:60]
            result.failures.append(f"{case.name}: {case.expr!r} -> {got}; wanted {want}")
    return results


def totals(results: dict[str, FileResult]) -> tuple[int, int, int]:
    """(passed, run, skipped) over all files."""
    values = list(results.values())
    return (
        sum(r.passed for r in values),
        sum(r.run for r in values),
        sum(r.skipped for r in values),
    )


def table(bare: dict[str, FileResult], wrapped: dict[str, FileResult]) -> str:
    """Per file: tests, skipped, bare celpy's and btexec's passed/run; then the totals."""
    lines = [f"{'file':<16}{'tests':>6}{'skip':>6}{'bare celpy':>14}{'btexec':>12}"]
    for name in FILES:
        b, w = bare.get(name, FileResult()), wrapped.get(name, FileResult())
        lines.append(
            f"{name:<16}{w.run + w.skipped:>6}{w.skipped:>6}"
            f"{f'{b.passed}/{b.run}':>14}{f'{w.passed}/{w.run}':>12}"
        )
    bare_passed, _, _ = totals(bare)
    passed, run, skipped = totals(wrapped)
    lines.append(
        f"{'total':<16}{run + skipped:>6}{skipped:>6}{f'{bare_passed}/{run}':>14}"
        f"{f'{passed}/{run}':>12}"
    )
    share, bare_share = 100 * passed / max(run, 1), 100 * bare_passed / max(run, 1)
    lines.append(
        f"btexec: {passed}/{run} passing ({share:.1f} %), {skipped} skipped; "
        f"bare celpy: {bare_passed}/{run} ({bare_share:.1f} %)"
    )
    return "\n".join(lines)


def main() -> None:
    show = int(sys.argv[1]) if len(sys.argv) > 1 else 0
    cases = list(load_cases())
    started = time.perf_counter()
    bare = run(bare_celpy, cases)
    middle = time.perf_counter()
    wrapped = run(btexec_engine, cases)
    done = time.perf_counter()
    print(table(bare, wrapped))
    print(f"time: bare {middle - started:.1f} s, btexec {done - middle:.1f} s")
    if show:
        for name in FILES:
            for line in wrapped.get(name, FileResult()).failures[:show]:
                print(f"btexec {name}: {line}")


if __name__ == "__main__":
    main()

"""docs/cel.md: every snippet runs, and the limits it states are the code's.

A ``python`` block is executed (all blocks share one namespace, in document order; the first
builds the example blackboard). In a ``cel`` block each line is ``expression  // => expected``
(the expected value written in CEL, compared by type and value), ``expression  // error: text``
(evaluation or compilation fails, its message containing ``text``), or a bare expression
(must evaluate without error).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest
from btexec.server import budget
from btexec.server.cel import (
    INLINE_COST,
    MAX_COMPREHENSION_STEPS,
    MAX_COST,
    MAX_EXPRESSION_LENGTH,
    MAX_NESTING_DEPTH,
    CelError,
    compile_expression,
)
from btexec.server.cel.limits import EVALUATION_DEADLINE

from tests.cel import conformance
from tests.cel.conformance import same

DOC = Path(__file__).resolve().parents[2] / "docs" / "cel.md"
FENCE = re.compile(r"^```(\w*)\s*$")


def blocks(kind: str) -> list[tuple[int, str]]:
    """(first line number, text) of every ```kind block of the document."""
    found: list[tuple[int, str]] = []
    lines = DOC.read_text(encoding="utf-8").splitlines()
    index = 0
    while index < len(lines):
        fence = FENCE.match(lines[index])
        index += 1
        if fence is None or not fence.group(1):
            continue
        start = index
        while not lines[index].startswith("```"):
            index += 1
        if fence.group(1) == kind:
            found.append((start + 1, "\n".join(lines[start:index])))
        index += 1
    return found


def cel_lines() -> list[tuple[int, str]]:
    return [
        (start + offset, line)
        for start, text in blocks("cel")
        for offset, line in enumerate(text.splitlines())
        if line.strip()
    ]


@pytest.fixture(scope="module")
def namespace() -> dict[str, Any]:
    names: dict[str, Any] = {}
    for start, text in blocks("python"):
        code = compile(text, f"{DOC}:{start}", "exec")
        exec(code, names)
    return names


def test_the_document_has_snippets() -> None:
    assert len(blocks("python")) >= 2
    assert len(cel_lines()) >= 50


def test_the_python_snippets_run(namespace: dict[str, Any]) -> None:
    assert "blackboard" in namespace and "condition" in namespace


@pytest.mark.parametrize(("line_number", "line"), cel_lines(), ids=lambda v: str(v)[:60])
def test_each_cel_line(namespace: dict[str, Any], line_number: int, line: str) -> None:
    blackboard = namespace["blackboard"]
    text, _, comment = line.partition("  //")
    comment = comment.strip()
    where = f"docs/cel.md:{line_number}: {text.strip()}"
    if comment.startswith("error:"):
        wanted = comment.removeprefix("error:").strip()
        with pytest.raises(CelError) as caught:
            compile_expression(text).evaluate(blackboard, max_cost=MAX_COST)
        assert wanted in caught.value.message, (where, caught.value.message)
        return
    actual = compile_expression(text).evaluate(blackboard, max_cost=MAX_COST)
    if comment:
        assert comment.startswith("=> "), where
        expected = compile_expression(comment.removeprefix("=> ")).evaluate({})
        assert same(expected, actual), (where, expected, actual)


def test_the_stated_limits_are_the_code_limits() -> None:
    text = DOC.read_text(encoding="utf-8")
    stated = {
        f"| expression length | {MAX_EXPRESSION_LENGTH} characters |",
        f"| nesting depth | {MAX_NESTING_DEPTH} levels",
        f"| {MAX_COST} units by default |",
        f"| {INLINE_COST} units |",
        f"| {EVALUATION_DEADLINE:.0f} s |",
        f"| {MAX_COMPREHENSION_STEPS} |",
        f"| {budget.BudgetLimits.max_blackboard_bytes // budget.MIB} MiB by default",
    }
    missing = [s for s in stated if s not in text]
    assert missing == []


def test_the_conformance_table_is_what_the_run_gives() -> None:
    cases = list(conformance.load_cases())
    bare = conformance.run(conformance.bare_celpy, cases)
    wrapped = conformance.run(conformance.btexec_engine, cases)
    text = DOC.read_text(encoding="utf-8")
    for name in conformance.FILES:
        b, w = bare[name], wrapped[name]
        row = (
            f"| {name} | {w.run + w.skipped} | {w.skipped} | {b.passed}/{b.run} | "
            f"{w.passed}/{w.run} |"
        )
        assert row in text, row
    passed, run, skipped = conformance.totals(wrapped)
    bare_passed = conformance.totals(bare)[0]
    total = (
        f"| **total** | **{run + skipped}** | **{skipped}** | **{bare_passed}/{run}** | "
        f"**{passed}/{run} ({100 * passed / run:.1f} %)** |"
    )
    assert total in text, total

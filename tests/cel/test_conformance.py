"""cel-spec conformance: btexec's engine must pass at least what bare celpy passes, per file,
and no fewer than the floors measured when this was written (so a regression fails).

Run with ``-s`` to see the table; ``python -m tests.cel.conformance 5`` lists failures.
"""

from __future__ import annotations

import pytest

from tests.cel import conformance

# btexec's passes per file when measured (celpy 0.5.0, cel-spec 508bd98); bare celpy in notes.
FLOORS = {
    "basic": 43,
    "comparisons": 361,
    "conversions": 108,
    "dynamic": 55,
    "enums": 3,
    "fields": 54,
    "fp_math": 30,
    "integer_math": 64,
    "lists": 39,
    "logic": 30,
    "macros": 44,
    "macros2": 8,
    "namespace": 14,
    "parse": 191,
    "plumbing": 5,
    "proto2": 14,
    "proto3": 2,
    "string": 51,
    "timestamps": 73,
    "type_deduction": 15,
    "wrappers": 0,
}


@pytest.fixture(scope="module")
def results() -> tuple[dict[str, conformance.FileResult], dict[str, conformance.FileResult]]:
    cases = list(conformance.load_cases())
    assert len(cases) == 1835  # all 21 files loaded
    return conformance.run(conformance.bare_celpy, cases), conformance.run(
        conformance.btexec_engine, cases
    )


def test_btexec_passes_at_least_what_bare_celpy_passes(
    results: tuple[dict[str, conformance.FileResult], dict[str, conformance.FileResult]],
) -> None:
    bare, wrapped = results
    print()
    print(conformance.table(bare, wrapped))
    worse = {
        name: (bare[name].passed, wrapped[name].passed)
        for name in conformance.FILES
        if wrapped[name].passed < bare[name].passed
    }
    assert worse == {}, f"btexec passes fewer than bare celpy (bare, btexec): {worse}"
    assert sum(r.passed for r in wrapped.values()) > sum(r.passed for r in bare.values()) + 150


def test_btexec_keeps_its_measured_floors(
    results: tuple[dict[str, conformance.FileResult], dict[str, conformance.FileResult]],
) -> None:
    _, wrapped = results
    below = {
        name: (wrapped[name].passed, floor)
        for name, floor in FLOORS.items()
        if wrapped[name].passed < floor
    }
    failures = [line for name in below for line in wrapped[name].failures[:5]]
    assert below == {}, f"below floor (passed, floor): {below}\n" + "\n".join(failures)


def test_the_core_files_pass_completely(
    results: tuple[dict[str, conformance.FileResult], dict[str, conformance.FileResult]],
) -> None:
    _, wrapped = results
    for name in ("basic", "lists", "logic", "macros", "namespace", "string", "integer_math"):
        assert wrapped[name].failed == 0, wrapped[name].failures

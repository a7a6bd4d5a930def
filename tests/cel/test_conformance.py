"""cel-spec conformance: at least 97 % of the cases run pass and at most 100 are skipped
(issue 10), no file below its measured floor, and btexec never worse than bare celpy.

Run with ``-s`` to see the table; ``python -m tests.cel.conformance 5`` lists failures.
"""

from __future__ import annotations

import pytest

from tests.cel import conformance

MIN_PASSING = 0.97
MAX_SKIPPED = 100

# btexec's passes per file when measured (celpy 0.5.0, cel-spec 508bd98): 1804 of 1810 run,
# 25 skipped (type_deduction's check-only cases: btexec has no type checker).
FLOORS = {
    "basic": 43,
    "comparisons": 406,
    "conversions": 109,
    "dynamic": 226,
    "enums": 79,
    "fields": 60,
    "fp_math": 30,
    "integer_math": 64,
    "lists": 39,
    "logic": 30,
    "macros": 44,
    "macros2": 46,
    "namespace": 14,
    "parse": 219,
    "plumbing": 5,
    "proto2": 118,
    "proto3": 85,
    "string": 51,
    "timestamps": 78,
    "type_deduction": 22,
    "wrappers": 36,
}

Results = tuple[dict[str, conformance.FileResult], dict[str, conformance.FileResult]]


@pytest.fixture(scope="module")
def results() -> Results:
    cases = list(conformance.load_cases())
    assert len(cases) == 1835  # all 21 files loaded
    bare = conformance.run(conformance.bare_celpy, cases)
    wrapped = conformance.run(conformance.btexec_engine, cases)
    print()
    print(conformance.table(bare, wrapped))
    return bare, wrapped


def test_passing_and_skipped_meet_the_threshold(results: Results) -> None:
    _, wrapped = results
    passed, run, skipped = conformance.totals(wrapped)
    failures = [line for r in wrapped.values() for line in r.failures]
    assert passed >= MIN_PASSING * run, (
        f"{passed}/{run} passing, below {MIN_PASSING:.0%}:\n" + "\n".join(failures)
    )
    assert skipped <= MAX_SKIPPED, f"{skipped} cases skipped, more than {MAX_SKIPPED}"


def test_only_check_only_cases_are_skipped() -> None:
    reasons = {c.skip for c in conformance.load_cases() if c.skip}
    assert reasons == {"check"}


def test_btexec_passes_at_least_what_bare_celpy_passes(results: Results) -> None:
    bare, wrapped = results
    worse = {
        name: (bare[name].passed, wrapped[name].passed)
        for name in conformance.FILES
        if wrapped[name].passed < bare[name].passed
    }
    assert worse == {}, f"btexec passes fewer than bare celpy (bare, btexec): {worse}"


def test_btexec_keeps_its_measured_floors(results: Results) -> None:
    _, wrapped = results
    below = {
        name: (wrapped[name].passed, floor)
        for name, floor in FLOORS.items()
        if wrapped[name].passed < floor
    }
    failures = [line for name in below for line in wrapped[name].failures[:5]]
    assert below == {}, f"below floor (passed, floor): {below}\n" + "\n".join(failures)


@pytest.mark.parametrize(
    "name",
    [n for n in conformance.FILES if n != "enums"],
)
def test_these_files_pass_completely(results: Results, name: str) -> None:
    _, wrapped = results
    assert wrapped[name].failed == 0, wrapped[name].failures


def test_the_known_failures_are_the_documented_ones(results: Results) -> None:
    """What remains non-conformant (docs/cel.md, "Not conformant"): a change shows up here."""
    _, wrapped = results
    failed = sorted(line.split(":", 1)[0] for r in wrapped.values() for line in r.failures)
    assert failed == sorted(KNOWN_FAILURES)


KNOWN_FAILURES = [
    # strong enums: btexec's enums are ints (legacy), so an enum's type is int
    "strong_proto2/type_global",
    "strong_proto2/type_nested",
    "strong_proto2/field_type",
    "strong_proto3/type_global",
    "strong_proto3/type_nested",
    "strong_proto3/field_type",
]

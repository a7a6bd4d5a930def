"""Quoting input in errors: at most 200 characters of it, one line, its length when cut."""

from __future__ import annotations

from btexec.skills.quoting import LONGEST_DETAILS, QUOTED, bounded, quote


def test_short_input_is_quoted_whole_on_one_line() -> None:
    assert quote("grasp") == "'grasp'"
    assert quote("a\nb") == "'a\\nb'"


def test_long_input_is_cut_with_its_length() -> None:
    quoted = quote("x" * 1_048_576)
    assert quoted.endswith("… (1,048,576 characters)")
    assert quoted.count("x") == QUOTED


def test_a_long_message_keeps_its_head_and_tail() -> None:
    message = "no object " + "y" * 100_000 + " (known: a, b)"
    shortened = bounded(message)
    assert len(shortened) < 2 * QUOTED + 100 < LONGEST_DETAILS
    assert shortened.startswith("no object yyy") and shortened.endswith("(known: a, b)")
    assert "characters elided" in shortened
    assert bounded("short") == "short"

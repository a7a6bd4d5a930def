"""The server commands' flag types and environment defaults, defined once (flag_types.py):
each refuses with its one message, and a BTEXEC_ variable fills a flag not given and is
named in its help, for `btexec serve` and `btexec web` alike."""

from __future__ import annotations

import argparse
from collections.abc import Callable

import pytest
from btexec.server.cli import _cel_cost, _depth, _register_timeout, build_parser
from btexec.server.compiler import DECODABLE_DEPTH
from btexec.server.flag_types import duration, env_flag, positive_duration, refusing


@pytest.mark.parametrize(
    ("parse", "text", "message"),
    [
        (duration, "12x", "'12x' is not a duration"),
        (duration, "-1", "'-1' is not a finite positive duration"),
        (positive_duration, "0", "'0' is not a duration > 0"),
        (_register_timeout, "soon", "not a number of seconds: 'soon'"),
        (_register_timeout, "0", "must be above 0 and at most"),
        (_depth, str(DECODABLE_DEPTH + 1), f"at most {DECODABLE_DEPTH} \\(protobuf"),
        (_depth, "0", "must be positive, got 0"),
        (_cel_cost, "1", "must be at least"),
    ],
)
def test_each_flag_type_refuses_with_its_one_message(
    parse: Callable[[str], object], text: str, message: str
) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match=message):
        parse(text)


def test_durations_read_their_units() -> None:
    assert duration("90m") == 5400 and duration("12H") == 43200 and duration("0") == 0
    assert positive_duration("1.5") == 1.5
    assert _depth(str(DECODABLE_DEPTH)) == DECODABLE_DEPTH


def test_refusing_names_the_text_and_the_value_read() -> None:
    even = refusing(int, lambda value: value % 2 == 1, "'{text}' reads {value}, odd")
    assert even(" 4") == 4
    with pytest.raises(argparse.ArgumentTypeError, match="' 7' reads 7, odd"):
        even(" 7")


def test_an_env_flag_takes_the_variable_unless_given_and_names_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    parser = argparse.ArgumentParser()
    env_flag(parser, "--wait", "BTEXEC_TEST_WAIT", "5m", "how long", type=duration)
    env_flag(parser, "--cell", "BTEXEC_TEST_CELL", "", "which cell", shown=None)
    monkeypatch.delenv("BTEXEC_TEST_WAIT", raising=False)
    assert parser.parse_args([]).wait == 300
    help_text = " ".join(parser.format_help().split())
    assert "how long (env BTEXEC_TEST_WAIT; default 5m)" in help_text
    assert "which cell (env BTEXEC_TEST_CELL)" in help_text

    parser = argparse.ArgumentParser()
    monkeypatch.setenv("BTEXEC_TEST_WAIT", "2h")
    env_flag(parser, "--wait", "BTEXEC_TEST_WAIT", "5m", "how long", type=duration)
    assert parser.parse_args([]).wait == 7200
    assert parser.parse_args(["--wait", "10"]).wait == 10


@pytest.mark.parametrize(
    ("argv", "env", "dest", "expected"),
    [
        (["serve"], "BTEXEC_KEEP_FOR", "keep_for", 3 * 3600.0),
        (["serve"], "BTEXEC_DB_OUTAGE_LIMIT", "db_outage_limit", 3 * 3600.0),
        (["serve"], "BTEXEC_CELL", "cell", "3h"),
        (["web"], "BTEXEC_ADDRESS", "executive", "3h"),
        (["web"], "BTEXEC_FLEET_DB", "fleet_db", "3h"),
    ],
)
def test_serve_and_web_read_their_variables(
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    argv: list[str],
    env: str,
    dest: str,
    expected: object,
) -> None:
    monkeypatch.setenv(env, "3h")
    assert getattr(build_parser().parse_args(argv), dest) == expected
    with pytest.raises(SystemExit):
        build_parser().parse_args([*argv, "--help"])
    assert f"env {env}" in " ".join(capsys.readouterr().out.split())

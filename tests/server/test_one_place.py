"""Concepts defined once (issue 14), checked where the one definition feeds several users:
the blackboard counter Retry, Loop and for-each share; the flag tables `btexec serve` builds
its limits and budgets from; the whole-number flag types; the role rows the executive and
the standalone world share."""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable

import pytest
from btexec.server.blackboard import Blackboard
from btexec.server.budget import BudgetLimits, budget_limits
from btexec.server.cli import _config, build_parser
from btexec.server.compiler import Limits
from btexec.server.flag_types import count, positive
from btexec.server.nodes.base import RuntimeNode
from btexec.server.nodes.counter import Counter
from btexec.server.security import roles as executive_roles
from btexec.skills import roles as shared_roles
from btexec.world import security as world_security

from .scripted import resolve


def test_a_counter_is_on_the_board_only_while_its_node_runs_and_follows_outside_writes() -> None:
    board = Blackboard(resolve)
    node = RuntimeNode("t", 1, "loop")
    with Counter(board, "i", node) as counter:
        assert board.get_int("i", -1) == 0 and counter.read() == 0
        counter.advance()
        assert board.get_int("i", -1) == 1
        board.set_counter("i", 7)  # written from outside: the node goes on from there
        assert counter.read() == 7
        counter.advance()
        assert board.get_int("i", -1) == 8
    assert "i" not in board


def test_a_counter_without_a_key_counts_without_touching_the_board() -> None:
    board = Blackboard(resolve)
    with Counter(board, "", RuntimeNode("t", 1, "retry")) as counter:
        counter.advance()
        counter.write(counter.read() + 2)
        assert counter.read() == 3
    assert len(board) == 0


def test_a_counter_is_removed_when_its_node_ends_by_an_exception() -> None:
    board = Blackboard(resolve)
    with pytest.raises(RuntimeError), Counter(board, "i", RuntimeNode("t", 1, "loop")):
        raise RuntimeError("canceled")
    assert "i" not in board


def _serve(*flags: str) -> argparse.Namespace:
    return build_parser().parse_args(["serve", *flags])


def test_every_limit_is_a_serve_flag_with_its_default_and_reaches_the_config() -> None:
    fields = [field.name for field in dataclasses.fields(Limits)]
    defaults = _config(_serve()).limits
    assert defaults == Limits()
    flags: list[str] = []
    for number, name in enumerate(fields, start=2):
        flags += [f"--{name.replace('_', '-')}", str(number)]
    given = _config(_serve(*flags)).limits
    assert [getattr(given, name) for name in fields] == list(range(2, 2 + len(fields)))


def test_every_budget_is_a_serve_flag_with_its_default_and_reaches_the_config() -> None:
    assert budget_limits(_serve()) == BudgetLimits()
    given = budget_limits(
        _serve(
            "--max-events-per-operation",
            "1,000",
            "--max-events-per-second",
            "20",
            "--max-record-bytes-per-operation",
            "2K",
            "--max-blackboard-bytes",
            "3M",
        )
    )
    assert given == BudgetLimits(1000, 20, 2048, 3 * 1024 * 1024)


@pytest.mark.parametrize(
    ("parse", "text", "message"),
    [
        (count, "x", "'x' is not a whole number"),
        (count, "-1", "'-1' is negative"),
        (positive, "1.5", "'1.5' is not a whole number"),
        (positive, "0", "must be positive, got 0"),
        (positive, "-5", "must be positive, got -5"),
    ],
)
def test_whole_number_flags_refuse_with_one_message(
    parse: Callable[[str], int], text: str, message: str
) -> None:
    with pytest.raises(argparse.ArgumentTypeError, match=message):
        parse(text)


def test_whole_number_flags_read_large_numbers_as_people_write_them() -> None:
    assert count("1,000_000") == 1_000_000 and count("0") == 0
    assert positive("50,000") == 50_000


def test_the_executive_guards_world_and_health_calls_as_the_world_does() -> None:
    world = world_security.ROLE_OF
    assert world == {**shared_roles.COMMON, **shared_roles.WORLD}
    for method, role in world.items():
        assert executive_roles.role_for(method) == role == world_security.role_for(method)
    assert world_security.role_for("/btexec.v1.WorldService/Reset") == "admin"
    assert executive_roles.role_for("/btexec.v1.WorldService/Reset") == "admin"
    assert world_security.role_for("/btexec.v1.WorldService/GetObject") == "viewer"
    assert world_security.role_for("/btexec.v1.WorldService/MoveRobot") == "operator"
    assert world_security.role_for("/grpc.health.v1.Health/Check") == ""

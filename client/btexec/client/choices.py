"""An enum member given as itself or by its name: how the builders take their choices
(``failure_policy="wait_for_all"``, ``operation="remove"``, ``breakpoint="after"``), and the
one wording of a name that is not one of them."""

from __future__ import annotations

import enum
from typing import TypeVar

E = TypeVar("E", bound=enum.Enum)


def choice(enum_type: type[E], value: E | str, what: str) -> E:
    """`value`, or the member of `enum_type` it names (in any case). A name that is none of
    them is a ValueError "`what` 'x' is not A or B" (`what` says where: "BT.Data: operation").
    Anything else is returned as given, for the caller's own check."""
    if not isinstance(value, str):
        return value
    try:
        return enum_type[value.upper()]
    except KeyError:
        *others, last = enum_type.__members__
        names = f"{', '.join(others)} or {last}" if others else last
        raise ValueError(f"{what} {value!r} is not {names}") from None

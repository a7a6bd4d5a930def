"""Declaring a skill: a function with a protobuf parameter message and return message."""

from __future__ import annotations

import asyncio
import inspect
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, overload

from btexec.skills.context import SkillContext
from btexec.skills.errors import SkillError
from btexec.v1 import skill_pb2
from google.protobuf import empty_pb2
from google.protobuf.message import Message

SkillFunction = Callable[[Any, SkillContext], Any]


class WrongResultType(TypeError):
    """A skill returned something other than its declared return message."""


@dataclass(frozen=True)
class ErrorCode:
    """A SkillError code a skill declares it may return: published in DescribeSkills
    (Skill.error_codes), shown by `btexec skills` and the client's skill help, and the
    title of the ExtendedStatus the executive makes of it."""

    code: int
    name: str
    description: str = ""

    def __post_init__(self) -> None:
        if isinstance(self.code, bool) or not isinstance(self.code, int):
            raise TypeError(f"error code {self.code!r} is not an int")
        if not self.code or not -(2**31) <= self.code < 2**31:
            raise ValueError(f"error code {self.code} must be a non-zero int32")
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"error code {self.code} needs a name")

    def __call__(self, message: str) -> SkillError:
        """The SkillError to raise: ``raise GRIPPER_JAMMED("jaw stuck at 12 mm")``."""
        return SkillError(message, self.code)

    def proto(self) -> skill_pb2.SkillErrorCode:
        return skill_pb2.SkillErrorCode(
            code=self.code, name=self.name, description=self.description
        )


ErrorLike = ErrorCode | tuple[int, str] | tuple[int, str, str]


@dataclass(frozen=True)
class Resource:
    """A piece of equipment a skill needs for its whole call: a named slot and the type of
    resource that fits (a Task binds the slot to one of the cell's resources, and the
    executive reserves it around the call, so two skills never drive one arm at once).
    `shared` marks read-only use (a camera it looks through): shared holders run together,
    an exclusive one runs alone. Published in DescribeSkills (Skill.resources), shown by
    `btexec skills` and the client's skill help."""

    name: str
    type: str = ""
    shared: bool = False
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.isidentifier():
            raise ValueError(f"resource slot name {self.name!r} is not an identifier")
        if not self.type:
            object.__setattr__(self, "type", self.name)  # slot "arm" needs an "arm"
        if not isinstance(self.type, str) or not self.type.isidentifier():
            raise ValueError(
                f"resource slot {self.name!r}: type {self.type!r} is not an identifier"
            )

    def proto(self) -> skill_pb2.ResourceSlot:
        return skill_pb2.ResourceSlot(
            name=self.name, type=self.type, shared=self.shared, description=self.description
        )


ResourceLike = Resource | str | tuple[str, str]
"""A Resource, a slot name (its type the same: "arm"), or (slot, type)."""


def _resources(skill_name: str, resources: Any) -> tuple[Resource, ...]:
    """Declared slots as Resources; a slot declared twice is refused."""
    found: dict[str, Resource] = {}
    for item in resources or ():
        if isinstance(item, Resource):
            slot = item
        elif isinstance(item, str):
            slot = Resource(item)
        else:
            slot = Resource(*item)
        if slot.name in found:
            raise ValueError(f"skill '{skill_name}': resource slot '{slot.name}' is declared twice")
        found[slot.name] = slot
    return tuple(found.values())


def _error_codes(skill_name: str, errors: Any) -> tuple[ErrorCode, ...]:
    """Declared codes as ErrorCodes; a code declared twice is refused."""
    found: dict[int, ErrorCode] = {}
    for item in errors or ():
        error = item if isinstance(item, ErrorCode) else ErrorCode(*item)
        if error.code in found:
            raise ValueError(f"skill '{skill_name}': error code {error.code} is declared twice")
        found[error.code] = error
    return tuple(found.values())


@dataclass(frozen=True)
class SkillDefinition:
    """One skill as a server publishes and runs it. Made by the @skill decorator; calling it
    calls the function, so skills stay testable as plain functions."""

    name: str
    function: SkillFunction
    parameters: type[Message]
    returns: type[Message]
    description: str = ""
    defaults: Message | None = None
    errors: tuple[ErrorCode, ...] = ()
    resources: tuple[Resource, ...] = ()
    is_async: bool = field(init=False)

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"skill name {self.name!r} is not a Python identifier")
        for role, cls in (("parameters", self.parameters), ("returns", self.returns)):
            if not (isinstance(cls, type) and issubclass(cls, Message)):
                raise TypeError(f"skill '{self.name}': {role} must be a protobuf message class")
        if self.defaults is not None and not isinstance(self.defaults, self.parameters):
            raise TypeError(
                f"skill '{self.name}': defaults must be a {self.parameters.DESCRIPTOR.full_name},"
                f" got {type(self.defaults).__name__}"
            )
        try:
            inspect.signature(self.function).bind(None, None)
        except TypeError as error:
            raise TypeError(f"skill '{self.name}' must take (params, context): {error}") from None
        object.__setattr__(self, "is_async", inspect.iscoroutinefunction(self.function))

    def __call__(self, params: Any, context: SkillContext) -> Any:
        return self.function(params, context)

    def default_parameters(self) -> Message:
        """A fresh parameter message holding the declared defaults."""
        params = self.parameters()
        if self.defaults is not None:
            params.CopyFrom(self.defaults)
        return params

    async def run(self, params: Message, context: SkillContext) -> Message:
        """Runs the function (sync ones in a thread) and checks what it returned."""
        if self.is_async:
            result = await self.function(params, context)
        else:
            result = await asyncio.to_thread(self.function, params, context)
        if result is None:
            return self.returns()
        if not isinstance(result, self.returns):
            raise WrongResultType(
                f"skill '{self.name}' returned {type(result).__name__},"
                f" expected {self.returns.DESCRIPTOR.full_name}"
            )
        return result


@overload
def skill(function: SkillFunction, /) -> SkillDefinition: ...


@overload
def skill(
    *,
    parameters: type[Message] = ...,
    returns: type[Message] = ...,
    description: str | None = ...,
    name: str | None = ...,
    defaults: Message | None = ...,
    errors: Iterable[ErrorLike] = ...,
    resources: Iterable[ResourceLike] = ...,
) -> Callable[[SkillFunction], SkillDefinition]: ...


def skill(
    function: SkillFunction | None = None,
    /,
    *,
    parameters: type[Message] = empty_pb2.Empty,
    returns: type[Message] = empty_pb2.Empty,
    description: str | None = None,
    name: str | None = None,
    defaults: Message | None = None,
    errors: Iterable[ErrorLike] = (),
    resources: Iterable[ResourceLike] = (),
) -> SkillDefinition | Callable[[SkillFunction], SkillDefinition]:
    """Declares a skill. `@skill` alone takes and returns google.protobuf.Empty.

    The name defaults to the function's name, the description to the first line of its
    docstring. The function takes (params, context) and returns a `returns` message (None
    means an empty one); it may be async or sync (sync runs in a thread). `errors` declares
    the SkillError codes it may raise: ErrorCode(code, name, description) or such tuples.
    `resources` declares the equipment it holds for its whole call: Resource(slot, type,
    shared=...), a slot name ("arm": type "arm") or (slot, type) tuples.
    """

    def wrap(fn: SkillFunction) -> SkillDefinition:
        summary = " ".join((inspect.getdoc(fn) or "").split("\n\n")[0].split())
        return SkillDefinition(
            name=name or fn.__name__,
            function=fn,
            parameters=parameters,
            returns=returns,
            description=description if description is not None else summary,
            defaults=defaults,
            errors=_error_codes(name or fn.__name__, errors),
            resources=_resources(name or fn.__name__, resources),
        )

    if function is not None:
        return wrap(function)
    return wrap

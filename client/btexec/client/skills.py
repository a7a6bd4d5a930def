"""The skills catalog: one generated class per skill the executive has registered.

``skills.echo(text="hi", number=2.0)`` makes a skill instance (a `SkillCall`):
its parameters are checked against the skill's parameter message as they are
given, its result goes to a blackboard key of its own (``echo_<hex>``, or
``return_value_key=``), and ``.result`` refers to that value. Placed where a
node is expected it becomes a Task. The message classes come from each
Skill's FileDescriptorSet, loaded into a pool private to the catalog.
"""

from __future__ import annotations

import inspect
import keyword
import uuid
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import Any, ClassVar

from btexec.client.blackboard_value import BlackboardValue, check_key, descriptor_of, key_prefix
from btexec.client.descriptors import ProtoRegistry
from btexec.client.parameters import fill_parameters, type_name
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import skill_pb2
from google.protobuf import any_pb2, descriptor_pool, empty_pb2, text_format
from google.protobuf.descriptor import Descriptor
from google.protobuf.message import Message


def _unpublished(skill: skill_pb2.Skill, what: str, full_name: str) -> ValueError:
    """A skill whose descriptors lack one of its own types: the catalog cannot build it."""
    return ValueError(
        f"skill {skill.id}: its {what} type {full_name} is not in its file_descriptor_set"
    )


@dataclass(frozen=True)
class SkillInfo:
    """What the catalog knows of one skill."""

    skill_id: str
    description: str
    parameter_class: type[Message]
    return_type: Descriptor | None
    defaults: Message
    server_address: str
    # The SkillError codes it declares: (code, name, description).
    error_codes: tuple[tuple[int, str, str], ...] = ()
    # The resource slots it declares: (slot, type, shared, description).
    resources: tuple[tuple[str, str, bool, str], ...] = ()

    @classmethod
    def from_proto(cls, skill: skill_pb2.Skill, registry: ProtoRegistry) -> SkillInfo:
        pool = None
        if skill.file_descriptor_set.file:
            pool = registry.add_file_set(skill.file_descriptor_set, skill.id)
        parameter_class: type[Message] | None = empty_pb2.Empty
        if skill.parameter_type:
            parameter_class = registry.message_class(skill.parameter_type, pool)
            if parameter_class is None:
                raise _unpublished(skill, "parameter", skill.parameter_type)
        assert parameter_class is not None
        return_type = None
        if skill.return_type:
            return_type = registry.find_descriptor(skill.return_type, pool)
            if return_type is None:
                raise _unpublished(skill, "return", skill.return_type)
        defaults = parameter_class()
        if skill.HasField("default_parameters"):
            if skill.default_parameters.TypeName() != descriptor_of(parameter_class).full_name:
                raise ValueError(
                    f"skill {skill.id}: its default parameters are a "
                    f"{skill.default_parameters.TypeName()}, not a "
                    f"{descriptor_of(parameter_class).full_name}"
                )
            defaults.ParseFromString(skill.default_parameters.value)
        return cls(
            skill.id,
            skill.description,
            parameter_class,
            return_type,
            defaults,
            skill.server_address,
            tuple((e.code, e.name, e.description) for e in skill.error_codes),
            tuple((r.name, r.type, r.shared, r.description) for r in skill.resources),
        )


class SkillCall:
    """One use of a skill in a tree: parameters, assignments and a result key.

    Instances come from the generated classes of a catalog (``skills.echo(...)``),
    which take the skill's parameters as keywords (and ``return_value_key``).
    """

    info: ClassVar[SkillInfo]
    skill_id: ClassVar[str]

    def __init__(self, *args: object, return_value_key: str | None = None, **parameters: object):
        if type(self) is SkillCall:
            raise TypeError("SkillCall is built by a skills catalog: use skills.<name>(...)")
        if args:
            raise TypeError(
                f"{self.skill_id} takes keyword parameters only (e.g. {self.skill_id}"
                f"({', '.join(f'{name}=...' for name in self.parameter_names()[:2])}))"
            )
        message = self.info.parameter_class()
        message.CopyFrom(self.info.defaults)
        self.assignments: dict[str, str] = fill_parameters(self.skill_id, message, parameters)
        self.parameters: Message = message
        self.return_value_key = (
            check_key(return_value_key, f"{self.skill_id}: return_value_key")
            if return_value_key is not None
            else f"{key_prefix(self.skill_id)}_{uuid.uuid4().hex}"
        )
        self.resources: dict[str, str] = {}  # slot -> cell resource (with_resources)
        self.conflict_handling_mode = bt_pb2.CONFLICT_HANDLING_MODE_UNSPECIFIED

    def with_resources(self, conflict_handling_mode: str | None = None, **slots: str) -> SkillCall:
        """Binds the skill's resource slots to the cell's resources, e.g.
        ``skills.move_joints(named_pose="home").with_resources(arm="panda")``; a slot left
        out binds to the cell's default. conflict_handling_mode "WAIT" (the default: queue
        until free) or "FAIL" (fail at once naming the holder). Returns the call itself."""
        declared = {slot for slot, *_ in self.info.resources}
        for slot, resource in slots.items():
            if slot not in declared:
                raise ValueError(
                    f"{self.skill_id} has no resource slot {slot!r} "
                    f"(its slots: {', '.join(sorted(declared)) or 'none'})"
                )
            if not isinstance(resource, str) or not resource:
                raise ValueError(f"{self.skill_id}: slot {slot!r} needs a resource name")
        self.resources.update(slots)
        if conflict_handling_mode is not None:
            modes = {"WAIT": bt_pb2.CONFLICT_HANDLING_MODE_WAIT}
            modes["FAIL"] = bt_pb2.CONFLICT_HANDLING_MODE_FAIL
            if conflict_handling_mode.upper() not in modes:
                raise ValueError(
                    f"{self.skill_id}: conflict_handling_mode is WAIT or FAIL, "
                    f"not {conflict_handling_mode!r}"
                )
            self.conflict_handling_mode = modes[conflict_handling_mode.upper()]
        return self

    @classmethod
    def parameter_names(cls) -> list[str]:
        return [field.name for field in descriptor_of(cls.info.parameter_class).fields]

    @property
    def result(self) -> BlackboardValue:
        """The skill's return value on the blackboard (present once the Task has run)."""
        return BlackboardValue(self.return_value_key, self.info.return_type)

    def proto(self) -> bt_pb2.BehaviorCall:
        """The btexec.v1.BehaviorCall that a Task of this instance carries."""
        parameters = any_pb2.Any()
        parameters.Pack(self.parameters)
        return bt_pb2.BehaviorCall(
            skill_id=self.skill_id,
            parameters=parameters,
            assignments=[
                bt_pb2.ParameterAssignment(parameter_path=path, cel_expression=cel)
                for path, cel in self.assignments.items()
            ],
            return_value_name=self.return_value_key,
            resources=self.resources,
            conflict_handling_mode=self.conflict_handling_mode,
        )

    def __repr__(self) -> str:
        given = text_format.MessageToString(self.parameters, as_one_line=True)
        assigned = " ".join(f"{path} <- {cel}" for path, cel in self.assignments.items())
        inside = "; ".join(part for part in (given, assigned) if part)
        return f"{self.skill_id}({inside}) -> {self.return_value_key}"


def _doc(info: SkillInfo) -> str:
    lines = [info.description or f"The skill {info.skill_id}.", ""]
    fields = descriptor_of(info.parameter_class).fields
    lines.append(f"Parameters ({descriptor_of(info.parameter_class).full_name}):")
    lines += [f"    {field.name}: {type_name(field)}" for field in fields] or ["    none"]
    lines.append("    return_value_key: the blackboard key of the result (default generated)")
    if info.return_type is not None:
        lines.append(f"Returns {info.return_type.full_name}:")
        lines += [f"    {field.name}: {type_name(field)}" for field in info.return_type.fields]
    if info.error_codes:  # what an on_failure status / BT.ExtendedStatusMatch can match
        lines.append(f"Errors (ExtendedStatus component {info.skill_id!r}):")
        lines += [f"    {code} {name}: {text}" for code, name, text in info.error_codes]
    if info.resources:  # what .with_resources(slot=...) binds (docs/resources.md)
        lines.append("Resources (slot: type; held for the whole call):")
        lines += [
            f"    {slot}: {type_}{' (shared)' if shared else ''}{f' - {text}' if text else ''}"
            for slot, type_, shared, text in info.resources
        ]
    return "\n".join(lines)


def skill_class(info: SkillInfo) -> type[SkillCall]:
    """A SkillCall subclass for one skill, with its signature and docs for completion."""
    name = key_prefix(info.skill_id.rsplit(".", 1)[-1])
    cls = type(name, (SkillCall,), {"info": info, "skill_id": info.skill_id, "__doc__": _doc(info)})
    cls.__module__ = __name__
    cls.__qualname__ = name
    parameters = [
        inspect.Parameter(
            field.name, inspect.Parameter.KEYWORD_ONLY, default=None, annotation=type_name(field)
        )
        for field in descriptor_of(info.parameter_class).fields
        if field.name.isidentifier() and not keyword.iskeyword(field.name)
    ]
    parameters.append(
        inspect.Parameter(
            "return_value_key", inspect.Parameter.KEYWORD_ONLY, default=None, annotation="str"
        )
    )
    cls.__signature__ = inspect.Signature(parameters)  # type: ignore[attr-defined]  # for help()
    return cls


class _Namespace:
    """One package level of dotted skill ids (``skills.ai.intrinsic.move``)."""

    def __init__(self, prefix: str, members: dict[str, object]) -> None:
        self._prefix = prefix
        self._members = members

    def __getattr__(self, name: str) -> object:
        try:
            return self._members[name]
        except KeyError:
            raise AttributeError(
                f"no skill or package {self._prefix}.{name}; there are: "
                f"{', '.join(sorted(self._members)) or 'none'}"
            ) from None

    def __dir__(self) -> list[str]:
        return sorted(self._members)

    def __repr__(self) -> str:
        return f"<skills package {self._prefix}: {', '.join(sorted(self._members))}>"


class Skills:
    """The catalog: ``skills.<id>`` is the skill's class; ``skills["a.b"]`` for any id."""

    def __init__(
        self, skills: Iterable[skill_pb2.Skill] = (), registry: ProtoRegistry | None = None
    ) -> None:
        self.registry = registry if registry is not None else ProtoRegistry()
        self._protos = list(skills)
        self._pool: descriptor_pool.DescriptorPool | None = None
        self._classes: dict[str, type[SkillCall]] = {}
        self._broken: dict[str, str] = {}
        for skill in self._protos:
            try:
                self._classes[skill.id] = skill_class(SkillInfo.from_proto(skill, self.registry))
            except ValueError as error:
                self._broken[skill.id] = str(error)
        self._attributes = self._attribute_tree()

    def descriptor_pool(self) -> descriptor_pool.DescriptorPool:
        """Every skill's message types in one pool: for reading and writing tree files."""
        if self._pool is None:
            from btexec.client.tree_files import descriptor_pool_for

            self._pool = descriptor_pool_for(s.file_descriptor_set for s in self._protos)
        return self._pool

    @classmethod
    def from_response(
        cls, response: skill_pb2.ListSkillsResponse, registry: ProtoRegistry | None = None
    ) -> Skills:
        return cls(response.skills, registry)

    def _attribute_tree(self) -> dict[str, object]:
        top: dict[str, object] = {}
        short: dict[str, list[type[SkillCall]]] = {}
        for skill_id, cls in self._classes.items():
            parts = skill_id.split(".")
            if len(parts) == 1:
                top[skill_id] = cls
                continue
            level = top
            for depth, part in enumerate(parts[:-1]):
                member = level.get(part)
                if not isinstance(member, _Namespace):
                    member = _Namespace(".".join(parts[: depth + 1]), {})
                    level[part] = member
                level = member._members
            level[parts[-1]] = cls
            short.setdefault(parts[-1], []).append(cls)
        for name, classes in short.items():
            if len(classes) == 1 and name not in top:
                top[name] = classes[0]
        return top

    def ids(self) -> list[str]:
        return sorted(self._classes)

    def __getattr__(self, name: str) -> Any:  # a generated skill class or a package namespace
        if name.startswith("__"):
            raise AttributeError(name)
        attributes = self.__dict__.get("_attributes", {})
        if name in attributes:
            return attributes[name]
        if name in self.__dict__.get("_broken", {}):
            raise AttributeError(f"skill {name} cannot be used: {self._broken[name]}")
        raise AttributeError(
            f"no skill {name!r}; the executive has: {', '.join(self.ids()) or 'no skills'}"
        )

    def __getitem__(self, skill_id: str) -> type[SkillCall]:
        if skill_id in self._classes:
            return self._classes[skill_id]
        if skill_id in self._broken:
            raise KeyError(f"skill {skill_id} cannot be used: {self._broken[skill_id]}")
        raise KeyError(
            f"no skill {skill_id!r}; the executive has: {', '.join(self.ids()) or 'no skills'}"
        )

    def __dir__(self) -> list[str]:
        return sorted({*self._attributes, "ids", "registry"})

    def __iter__(self) -> Iterator[type[SkillCall]]:
        return iter(self._classes.values())

    def __len__(self) -> int:
        return len(self._classes)

    def __contains__(self, skill_id: object) -> bool:
        return skill_id in self._classes

    def __repr__(self) -> str:
        return f"<Skills: {', '.join(self.ids()) or 'none'}>"

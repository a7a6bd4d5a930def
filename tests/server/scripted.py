"""Scripted in-process skills and a tiny tree-building vocabulary for interpreter tests.

The skills are real code with real behaviour (echo, fail n times, sleep), called
through the same SkillInvoker interface the SkillRegistry serves; only the gRPC hop
is left out, so node semantics can be tested fast and without wall-clock sleeps.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from btexec.server.skill_registry import SkillCallError
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import skill_pb2
from google.protobuf import (
    any_pb2,
    descriptor_pb2,
    descriptor_pool,
    json_format,
    message_factory,
)
from google.protobuf.message import Message

R = bt.FailureReason
SkillFn = Callable[[dict[str, Any]], Awaitable[dict[str, Any]]]

F = descriptor_pb2.FieldDescriptorProto
_FIELDS = [
    ("text", F.TYPE_STRING),
    ("number", F.TYPE_DOUBLE),
    ("flag", F.TYPE_BOOL),
    ("values", F.TYPE_DOUBLE),
    ("tag", F.TYPE_STRING),
    ("n", F.TYPE_INT64),
    ("seconds", F.TYPE_DOUBLE),
    ("score", F.TYPE_DOUBLE),
    ("i", F.TYPE_INT64),
    ("c", F.TYPE_INT64),
    ("message", F.TYPE_STRING),
    ("attempt", F.TYPE_INT64),
]


def _params_class() -> type[Message]:
    """One test message for every scripted skill's parameters and results."""
    pool = descriptor_pool.Default()
    try:
        return message_factory.GetMessageClass(pool.FindMessageTypeByName("btexec.tests.Params"))
    except KeyError:
        pass
    file = descriptor_pb2.FileDescriptorProto(
        name="btexec/tests/params.proto", package="btexec.tests", syntax="proto3"
    )
    message = file.message_type.add(name="Params")
    for number, (name, kind) in enumerate(_FIELDS, start=1):
        label = F.LABEL_REPEATED if name == "values" else F.LABEL_OPTIONAL
        message.field.add(name=name, number=number, type=kind, label=label)
    pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("btexec.tests.Params"))


Params = _params_class()


@dataclass
class Info:
    parameter_class: type[Message] = Params
    return_class: type[Message] = Params


@dataclass
class Call:
    skill_id: str
    parameters: dict[str, Any]
    context: skill_pb2.SkillContext


@dataclass
class ScriptedSkills:
    """Skills over google.protobuf.Struct parameters and results."""

    skills: dict[str, SkillFn] = field(default_factory=dict)
    calls: list[Call] = field(default_factory=list)
    cancelled: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.fail_counts: dict[str, int] = {}
        self.skills.update(
            echo=self._echo, fail=self._fail, fail_n_times=self._fail_n_times, sleep=self._sleep
        )

    async def _echo(self, params: dict[str, Any]) -> dict[str, Any]:
        return params

    async def _fail(self, params: dict[str, Any]) -> dict[str, Any]:
        raise SkillCallError(
            R.FAILURE_REASON_SKILL_ERROR,
            f"skill 'fail' failed (code 7): {params.get('message', 'boom')}",
        )

    async def _fail_n_times(self, params: dict[str, Any]) -> dict[str, Any]:
        tag = params.get("tag", "")
        seen = self.fail_counts.get(tag, 0) + 1
        self.fail_counts[tag] = seen
        if seen <= params.get("n", 0):
            raise SkillCallError(R.FAILURE_REASON_SKILL_ERROR, f"attempt {seen} fails")
        return {"attempt": seen}

    async def _sleep(self, params: dict[str, Any]) -> dict[str, Any]:
        try:
            await asyncio.sleep(params.get("seconds", 0))
        except asyncio.CancelledError:
            self.cancelled.append("sleep")
            raise
        return {}

    def get(self, skill_id: str) -> Info | None:
        return Info() if skill_id in self.skills else None

    async def call(
        self,
        skill_id: str,
        parameters: Message,
        context: skill_pb2.SkillContext,
        timeout: float | None,
    ) -> any_pb2.Any:
        params = json_format.MessageToDict(
            parameters, preserving_proto_field_name=True, always_print_fields_with_no_presence=True
        )
        for key in ("n", "i", "c", "attempt"):
            if key in params:
                params[key] = int(params[key])
        self.calls.append(Call(skill_id, params, context))
        try:
            result = await asyncio.wait_for(self.skills[skill_id](params), timeout)
        except TimeoutError:
            raise SkillCallError(
                R.FAILURE_REASON_TIMEOUT, f"skill '{skill_id}' timed out"
            ) from None
        packed = any_pb2.Any()
        packed.Pack(json_format.ParseDict(result, Params()))
        return packed

    def called(self, skill_id: str) -> list[dict[str, Any]]:
        return [c.parameters for c in self.calls if c.skill_id == skill_id]


def resolve(value: any_pb2.Any) -> Message:
    """Unpack well-known and btexec types from the default pool."""
    name = value.type_url.rsplit("/", 1)[-1]
    try:
        descriptor = descriptor_pool.Default().FindMessageTypeByName(name)
    except KeyError:
        raise KeyError(f"unknown message type '{name}'") from None
    message = message_factory.GetMessageClass(descriptor)()
    value.Unpack(message)
    return message


class Ids:
    def __init__(self) -> None:
        self.next = 0

    def __call__(self) -> int:
        self.next += 1
        return self.next


ids = Ids()


def node(**kind: Any) -> bt.Node:
    name = kind.pop("name", "")
    decorator = kind.pop("condition", None)
    n = bt.Node(id=kind.pop("id", None) or ids(), name=name, **kind)
    if decorator is not None:
        n.decorators.condition.CopyFrom(decorator)
    return n


def task(
    skill: str,
    key: str = "",
    name: str = "",
    condition: bt.Condition | None = None,
    timeout: float | None = None,
    assign: dict[str, str] | None = None,
    id: int = 0,
    **params: Any,
) -> bt.Node:
    call = bt.BehaviorCall(skill_id=skill, return_value_name=key)
    call.parameters.Pack(json_format.ParseDict(params, Params()))
    for path, cel in (assign or {}).items():
        call.assignments.add(parameter_path=path, cel_expression=cel)
    if timeout is not None:
        call.timeout.FromMilliseconds(int(timeout * 1000))
    return node(
        task=bt.TaskNode(call_behavior=call), name=name or skill, condition=condition, id=id
    )


def seq(*children: bt.Node, **kw: Any) -> bt.Node:
    return node(sequence=bt.SequenceNode(children=children), **kw)


def par(*children: bt.Node, policy: int = 0, **kw: Any) -> bt.Node:
    return node(parallel=bt.ParallelNode(children=children, failure_policy=policy), **kw)  # type: ignore[arg-type]


def cel(text: str) -> bt.Condition:
    return bt.Condition(blackboard=bt.BlackboardExpression(cel_expression=text))


def all_of(*conditions: bt.Condition) -> bt.Condition:
    return bt.Condition(all_of=bt.LogicalCompound(conditions=conditions))


def any_of(*conditions: bt.Condition) -> bt.Condition:
    return bt.Condition(any_of=bt.LogicalCompound(conditions=conditions))


def not_(condition: bt.Condition) -> bt.Condition:
    return bt.Condition(**{"not": condition})


def subtree_condition(root: bt.Node) -> bt.Condition:
    return bt.Condition(behavior_tree=bt.BehaviorTree(root=root))


def retry(
    child: bt.Node, max_tries: int = 0, recovery: bt.Node | None = None, key: str = "", **kw: Any
) -> bt.Node:
    r = bt.RetryNode(child=child, max_tries=max_tries, retry_counter_key=key)
    if recovery is not None:
        r.recovery.CopyFrom(recovery)
    return node(retry=r, **kw)


def loop(
    do: bt.Node, max_times: int = 0, while_: bt.Condition | None = None, key: str = "", **kw: Any
) -> bt.Node:
    lp = bt.LoopNode(max_times=max_times, loop_counter_key=key)
    lp.do.CopyFrom(do)
    if while_ is not None:
        getattr(lp, "while").CopyFrom(while_)
    return node(loop=lp, **kw)


def branch(
    if_: bt.Condition, then: bt.Node | None = None, else_: bt.Node | None = None, **kw: Any
) -> bt.Node:
    b = bt.BranchNode()
    getattr(b, "if").CopyFrom(if_)
    if then is not None:
        b.then.CopyFrom(then)
    if else_ is not None:
        getattr(b, "else").CopyFrom(else_)
    return node(branch=b, **kw)


def selector(*branches: tuple[bt.Condition, bt.Node], **kw: Any) -> bt.Node:
    return node(
        selector=bt.SelectorNode(
            branches=[bt.SelectorNode.Branch(condition=c, node=n) for c, n in branches]
        ),
        **kw,
    )


def fallback(*tries: tuple[bt.Condition | None, bt.Node], **kw: Any) -> bt.Node:
    out = bt.FallbackNode()
    for c, n in tries:
        t = out.tries.add(node=n)
        if c is not None:
            t.condition.CopyFrom(c)
    return node(fallback=out, **kw)


def data_cel(key: str, text: str, **kw: Any) -> bt.Node:
    return node(
        data=bt.DataNode(
            create_or_update=bt.DataNode.CreateOrUpdate(blackboard_key=key, cel_expression=text)
        ),
        **kw,
    )


def data_proto(key: str, value: Message, **kw: Any) -> bt.Node:
    write = bt.DataNode.CreateOrUpdate(blackboard_key=key)
    write.proto.Pack(value)
    return node(data=bt.DataNode(create_or_update=write), **kw)


def remove(key: str, **kw: Any) -> bt.Node:
    return node(data=bt.DataNode(remove=bt.DataNode.Remove(blackboard_key=key)), **kw)


def fail(message: str = "", **kw: Any) -> bt.Node:
    return node(fail=bt.FailNode(failure_message=message), **kw)


def debug(fail_on_resume: bool = False, **kw: Any) -> bt.Node:
    return node(debug=bt.DebugNode(fail_on_resume=fail_on_resume), **kw)


def subtree(root: bt.Node, tree_id: str = "", **kw: Any) -> bt.Node:
    return node(sub_tree=bt.SubTreeNode(tree=bt.BehaviorTree(root=root, tree_id=tree_id)), **kw)


def tree(root: bt.Node, name: str = "test") -> bt.BehaviorTree:
    return bt.BehaviorTree(name=name, root=root)

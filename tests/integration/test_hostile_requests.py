"""A table of hostile requests over raw gRPC, each with the status it must get.

One real `btexec serve` (with the world in-process and a real skill server), the
skill server itself and a standalone world server take every row. After each row
the target answers its health check SERVING, and no server has printed an
ERROR-level line or a traceback. Rows are raw bytes, so truncated, corrupt and
deeply nested messages reach the server exactly as an attacker would send them.
All rows run and the failures are reported together (with their count), so the
table also measures how far today's code is from its promises.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import grpc
import pytest
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import blackboard_pb2 as bb
from btexec.v1 import diagnostics_pb2, executive_pb2, skill_pb2, world_pb2
from btexec.v1 import executive_pb2 as ex
from google.protobuf import any_pb2, duration_pb2, struct_pb2, wrappers_pb2
from google.protobuf.descriptor import ServiceDescriptor
from grpc_health.v1 import health_pb2, health_pb2_grpc

from tests.support.loop_lag import LOOP_LAG_LIMIT, loop_figures_sync, loop_lag_max_sync
from tests.support.processes import (
    PYTHON,
    ServerProcess,
    executive_argv,
    skill_server_argv,
    started,
)

Code = grpc.StatusCode
OK = Code.OK
INVALID = Code.INVALID_ARGUMENT
NOT_FOUND = Code.NOT_FOUND
MEGABYTE = "x" * (1024 * 1024)
MAX_DEPTH = 47  # the documented largest tree depth (README "Limits")
LONGEST_TIMEOUT = 30 * 24 * 3600
QUOTE_ROOM = 250  # "an error message quotes at most ~200 characters of any input"


@dataclass(frozen=True)
class Row:
    """One hostile request: where it goes, its raw bytes, and the answer it must get."""

    name: str
    target: str  # "executive", "skills", "world", or "proxy" (an executive forwarding to it)
    method: str  # "/package.Service/Method"
    payload: bytes
    code: Code
    details: str = ""  # a regular expression the status details must match
    stream: bool = False  # server streaming
    bidi: bool = False  # both streaming (reflection)


@dataclass
class Servers:
    executive: ServerProcess
    skills: ServerProcess
    world: ServerProcess
    proxy: ServerProcess
    done: str  # a finished operation with blackboard key "k"


# -- building requests ---------------------------------------------------------


def method(service: ServiceDescriptor, name: str) -> str:
    return f"/{service.full_name}/{name}"


EXECUTIVE = executive_pb2.DESCRIPTOR.services_by_name["ExecutiveService"]
BLACKBOARD = bb.DESCRIPTOR.services_by_name["BlackboardService"]
REGISTRY = skill_pb2.DESCRIPTOR.services_by_name["SkillRegistry"]
SKILL = skill_pb2.DESCRIPTOR.services_by_name["SkillService"]
WORLD = world_pb2.DESCRIPTOR.services_by_name["WorldService"]
DIAGNOSTICS = diagnostics_pb2.DESCRIPTOR.services_by_name["DiagnosticsService"]
HEALTH = health_pb2.DESCRIPTOR.services_by_name["Health"]


def _varint(value: int) -> bytes:
    out = bytearray()
    while True:
        low, value = value & 0x7F, value >> 7
        out.append(low | (0x80 if value else 0))
        if not value:
            return bytes(out)


def _field(number: int, payload: bytes) -> bytes:
    """A length-delimited field, built by hand (protobuf itself refuses deep nesting)."""
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


def _task(node_id: int, skill: str = "noop", timeout: duration_pb2.Duration | None = None) -> bytes:
    call = bt.BehaviorCall(skill_id=skill)
    if timeout is not None:
        call.timeout.CopyFrom(timeout)
    return bt.Node(id=node_id, task=bt.TaskNode(call_behavior=call)).SerializeToString()


def _create(root: bytes, tree_id: str = "t") -> bytes:
    """CreateOperationRequest{behavior_tree: {tree_id, root}} around serialized root bytes."""
    tree = bt.BehaviorTree(tree_id=tree_id).SerializeToString() + _field(3, root)
    return _field(1, tree)


def sequences(depth: int) -> bytes:
    """A chain of Sequences `depth` levels above a Task with a timeout (the deepest leaf)."""
    node = _task(depth + 1, timeout=duration_pb2.Duration(seconds=5))
    for level in range(depth, 0, -1):
        node = bt.Node(id=level).SerializeToString() + _field(11, _field(1, node))
    return _create(node)


def retries(depth: int) -> bytes:
    node = _task(depth + 1)
    for level in range(depth, 0, -1):
        node = bt.Node(id=level).SerializeToString() + _field(15, _field(1, node))
    return _create(node)


def subtrees(depth: int) -> bytes:
    """SubTree in SubTree: each level is Node > SubTreeNode > BehaviorTree > Node."""
    node = _task(1)
    for level in range(depth, 0, -1):
        tree = bt.BehaviorTree(tree_id=f"s{level}").SerializeToString() + _field(3, node)
        node = bt.Node(id=1).SerializeToString() + _field(20, _field(1, tree))
    return _create(node)


def negations(depth: int) -> bytes:
    """A decorator condition of `depth` nested `not`s (no tree depth at all)."""
    condition = bt.Condition(blackboard=bt.BlackboardExpression(cel_expression="true"))
    raw = condition.SerializeToString()
    for _ in range(depth):
        raw = _field(5, raw)
    node = bt.Node(id=1, debug=bt.DebugNode()).SerializeToString() + _field(3, _field(1, raw))
    return _create(node)


def task_tree(duration: duration_pb2.Duration) -> bytes:
    return _create(_task(1, "sleep", duration))


def tree_request(root: bt.Node) -> bytes:
    request = ex.CreateOperationRequest(behavior_tree=bt.BehaviorTree(tree_id="t", root=root))
    return request.SerializeToString()


def cel_condition(text: str) -> bt.Node:
    node = bt.Node(id=1, debug=bt.DebugNode())
    node.decorators.condition.blackboard.cel_expression = text
    return node


def d(seconds: int, nanos: int = 0) -> duration_pb2.Duration:
    return duration_pb2.Duration(seconds=seconds, nanos=nanos)


BAD_DURATIONS: dict[str, tuple[duration_pb2.Duration, str]] = {
    "9e9 s": (d(9_000_000_000), r"exceeds the longest timeout, 30 days"),
    "2^63-1 s": (d(2**63 - 1), r"outside the Duration range"),
    "-2^63 s": (d(-(2**63)), r"outside the Duration range"),
    "negative": (d(-1), r"negative"),
    "nanos 1e9": (d(1, 1_000_000_000), r"nanos 1000000000 .*999,999,999"),
    "nanos -1e9": (d(-1, -1_000_000_000), r"nanos"),
    "nanos 2^31-1": (d(0, 2**31 - 1), r"nanos"),
    "mixed signs +-": (d(1, -1), r"signs"),
    "mixed signs -+": (d(-1, 1), r"signs"),
    "30 days + 1 ns": (d(LONGEST_TIMEOUT, 1), r"30 days"),
}


# -- the table -----------------------------------------------------------------


GARBAGE: dict[str, bytes] = {
    "truncated varint": b"\xff",
    "truncated length": b"\x0a\x05ab",
    "field number 0": b"\x00",
    "end-group without start": b"\x0c",
}


def garbage_rows(target: str, service: ServiceDescriptor, kinds: tuple[str, ...]) -> list[Row]:
    rows = []
    for rpc in service.methods:
        if rpc.client_streaming:
            continue  # reflection's stream is covered by its own row
        for kind in kinds:
            rows.append(
                Row(
                    f"{target} {rpc.name}: {kind}",
                    target,
                    method(service, rpc.name),
                    GARBAGE[kind],
                    INVALID,
                    rf"request is not a valid {re.escape(rpc.input_type.full_name)}: ",
                    stream=rpc.server_streaming,
                )
            )
    return rows


def name_rows(done: str) -> list[Row]:
    rows = []
    named: list[tuple[str, Callable[[str], bytes], bool]] = [
        ("StartOperation", lambda n: ex.StartOperationRequest(name=n).SerializeToString(), False),
        ("GetOperation", lambda n: ex.GetOperationRequest(name=n).SerializeToString(), False),
        ("CancelOperation", lambda n: ex.CancelOperationRequest(name=n).SerializeToString(), False),
        ("WaitOperation", lambda n: ex.WaitOperationRequest(name=n).SerializeToString(), False),
        ("DeleteOperation", lambda n: ex.DeleteOperationRequest(name=n).SerializeToString(), False),
        (
            "SuspendOperation",
            lambda n: ex.SuspendOperationRequest(name=n).SerializeToString(),
            False,
        ),
        ("ResumeOperation", lambda n: ex.ResumeOperationRequest(name=n).SerializeToString(), False),
        ("WatchOperation", lambda n: ex.WatchOperationRequest(name=n).SerializeToString(), True),
    ]
    for rpc, build, stream in named:
        path = method(EXECUTIVE, rpc)
        rows += [
            Row(
                f"{rpc}: unknown operation",
                "executive",
                path,
                build("operations/nope"),
                NOT_FOUND,
                "nope",
                stream,
            ),
            Row(f"{rpc}: empty name", "executive", path, build(""), INVALID, "name", stream),
            Row(
                f"{rpc}: 1 MB name",
                "executive",
                path,
                build("operations/" + MEGABYTE),
                INVALID,
                r"name is 1,048,587 characters; the limit is \d+",
                stream,
            ),
        ]
    boards: list[tuple[str, Callable[[str, str], bytes]]] = [
        ("GetValue", lambda o, k: bb.GetValueRequest(operation=o, key=k).SerializeToString()),
        ("DeleteValue", lambda o, k: bb.DeleteValueRequest(operation=o, key=k).SerializeToString()),
        (
            "AwaitValue",
            lambda o, k: bb.AwaitValueRequest(operation=o, key=k, timeout=d(0)).SerializeToString(),
        ),
        (
            "UpdateValue",
            lambda o, k: bb.UpdateValueRequest(
                operation=o, key=k, value=_packed(wrappers_pb2.Int64Value(value=1))
            ).SerializeToString(),
        ),
    ]
    for rpc, build_board in boards:
        path = method(BLACKBOARD, rpc)
        rows += [
            Row(
                f"{rpc}: unknown operation", "executive", path, build_board("nope", "k"), NOT_FOUND
            ),
            Row(
                f"{rpc}: 1 MB operation",
                "executive",
                path,
                build_board(MEGABYTE, "k"),
                INVALID,
                r"operation is 1,048,576 characters; the limit is \d+",
            ),
            Row(
                f"{rpc}: 1 MB key",
                "executive",
                path,
                build_board(done, MEGABYTE),
                INVALID,
                r"key is 1,048,576 characters; the limit is \d+",
            ),
            Row(f"{rpc}: empty key", "executive", path, build_board(done, ""), INVALID, "key"),
        ]
    for rpc, build_op in [
        ("ListValues", lambda o: bb.ListValuesRequest(operation=o).SerializeToString()),
        (
            "Evaluate",
            lambda o: bb.EvaluateRequest(operation=o, cel_expression="1").SerializeToString(),
        ),
    ]:
        path = method(BLACKBOARD, rpc)
        rows += [
            Row(f"{rpc}: unknown operation", "executive", path, build_op("nope"), NOT_FOUND),
            Row(f"{rpc}: 1 MB operation", "executive", path, build_op(MEGABYTE), INVALID, "limit"),
            Row(f"{rpc}: empty operation", "executive", path, build_op(""), INVALID, "operation"),
        ]
    return rows


def _packed(message: object) -> any_pb2.Any:
    packed = any_pb2.Any()
    packed.Pack(message)  # type: ignore[arg-type]
    return packed


def duration_rows(done: str) -> list[Row]:
    rows = []
    create = method(EXECUTIVE, "CreateOperation")
    wait = method(EXECUTIVE, "WaitOperation")
    await_value = method(BLACKBOARD, "AwaitValue")
    for label, (duration, expected) in BAD_DURATIONS.items():
        rows += [
            Row(
                f"Task timeout {label}",
                "executive",
                create,
                task_tree(duration),
                INVALID,
                r"root\.task\.call_behavior\.timeout: .*" + expected,
            ),
            Row(
                f"WaitOperation timeout {label}",
                "executive",
                wait,
                ex.WaitOperationRequest(name=done, timeout=duration).SerializeToString(),
                INVALID,
                r"timeout: .*" + expected,
            ),
            Row(
                f"AwaitValue timeout {label}",
                "executive",
                await_value,
                bb.AwaitValueRequest(operation=done, key="k", timeout=duration).SerializeToString(),
                INVALID,
                r"timeout: .*" + expected,
            ),
        ]
    register = method(REGISTRY, "RegisterSkillServer")
    for label in ("9e9 s", "2^63-1 s", "negative", "nanos 1e9", "mixed signs +-"):
        duration = BAD_DURATIONS[label][0]
        rows.append(
            Row(
                f"RegisterSkillServer timeout {label}",
                "executive",
                register,
                skill_pb2.RegisterSkillServerRequest(
                    address="127.0.0.1:1", timeout=duration
                ).SerializeToString(),
                INVALID,
                r"timeout: ",
            )
        )
    for label in ("2^63-1 s", "-2^63 s", "negative", "nanos 1e9", "nanos -1e9", "mixed signs +-"):
        for field in ("initial_delay", "max_delay"):
            backoff = bt.Backoff(**{field: BAD_DURATIONS[label][0]})
            retry = bt.Node(id=1, retry=bt.RetryNode(child=bt.Node(id=2, fail=bt.FailNode())))
            retry.retry.backoff.CopyFrom(backoff)
            rows.append(
                Row(
                    f"Retry backoff {field} {label}",
                    "executive",
                    create,
                    tree_request(retry),
                    INVALID,
                    rf"root\.retry\.backoff\.{field}: ",
                )
            )
    longest = d(LONGEST_TIMEOUT)
    rows += [
        Row("Task timeout 0 s", "executive", create, task_tree(d(0)), INVALID, "positive"),
        Row("Task timeout 30 days", "executive", create, task_tree(longest), OK),
        Row(
            "WaitOperation timeout 30 days",
            "executive",
            wait,
            ex.WaitOperationRequest(name=done, timeout=longest).SerializeToString(),
            OK,
        ),
        Row(
            "AwaitValue timeout 30 days",
            "executive",
            await_value,
            bb.AwaitValueRequest(operation=done, key="k", timeout=longest).SerializeToString(),
            OK,
        ),
    ]
    return rows


def depth_rows() -> list[Row]:
    create = method(EXECUTIVE, "CreateOperation")
    nesting = r"nest deeper than 100 levels"
    return [
        Row("depth: Sequences at the limit", "executive", create, sequences(MAX_DEPTH), OK),
        Row("depth: Retries at the limit", "executive", create, retries(MAX_DEPTH), OK),
        Row(
            "depth: Sequences past the limit",
            "executive",
            create,
            sequences(MAX_DEPTH + 1),
            INVALID,
            nesting,
        ),
        Row(
            "depth: Retries past the limit",
            "executive",
            create,
            retries(MAX_DEPTH + 1),
            INVALID,
            rf"deeper than {MAX_DEPTH} levels",
        ),
        Row("depth: 31 SubTrees decode", "executive", create, subtrees(31), OK),
        Row("depth: 33 SubTrees do not", "executive", create, subtrees(33), INVALID, nesting),
        Row("depth: 40 nested nots decode", "executive", create, negations(40), OK),
        Row("depth: 200 nested nots", "executive", create, negations(200), INVALID, nesting),
        Row("depth: 60,000 nested nots", "executive", create, negations(60_000), INVALID, nesting),
        Row(
            "depth: 1,000 Sequences",
            "executive",
            create,
            sequences(1000),
            INVALID,
            nesting,
        ),
        Row(
            "depth: deeply nested Struct on the blackboard",
            "executive",
            method(BLACKBOARD, "UpdateValue"),
            b"",  # filled per run (needs the operation's name)
            INVALID,
            r"value: ",
        ),
    ]


def tree_rows() -> list[Row]:
    create = method(EXECUTIVE, "CreateOperation")
    policy = bt.Node(id=1, parallel=bt.ParallelNode(failure_policy=42))  # type: ignore[arg-type]
    huge_skill = bt.Node(id=1, task=bt.TaskNode(call_behavior=bt.BehaviorCall(skill_id=MEGABYTE)))
    assignment = bt.Node(
        id=1,
        task=bt.TaskNode(
            call_behavior=bt.BehaviorCall(
                skill_id="echo",
                assignments=[bt.ParameterAssignment(parameter_path="text", cel_expression="'a' +")],
            )
        ),
    )
    wrong_params = bt.Node(
        id=1,
        task=bt.TaskNode(
            call_behavior=bt.BehaviorCall(
                skill_id="echo",
                parameters=any_pb2.Any(
                    type_url="type.googleapis.com/btexec.examples.v1.EchoParams", value=b"\xff"
                ),
            )
        ),
    )
    return [
        Row("tree: missing", "executive", create, b"", INVALID, "behavior_tree: missing"),
        Row("tree: no root", "executive", create, _field(1, b""), INVALID, "root: missing"),
        Row(
            "tree: unknown failure policy",
            "executive",
            create,
            tree_request(policy),
            INVALID,
            "unknown failure policy 42",
        ),
        Row("tree: bad CEL", "executive", create, tree_request(cel_condition("a >")), INVALID),
        Row("tree: empty CEL", "executive", create, tree_request(cel_condition(" ")), INVALID),
        Row("tree: bad assignment CEL", "executive", create, tree_request(assignment), INVALID),
        Row(
            "tree: 1 MB skill id",
            "executive",
            create,
            tree_request(huge_skill),
            INVALID,
            "skill",
        ),
        Row(
            "tree: corrupt skill parameters",
            "executive",
            create,
            tree_request(wrong_params),
            INVALID,
            "not a valid btexec.examples.v1.EchoParams",
        ),
        Row(
            "tree: bad UTF-8 in tree_id",
            "executive",
            create,
            _field(1, _field(2, b"\xff\xfe")),
            INVALID,
            "not valid UTF-8",
        ),
        Row(
            "tree: 1 MB tree id",
            "executive",
            create,
            tree_request_with_id(MEGABYTE),
            INVALID,
            "tree_id",
        ),
        Row(
            "tree: unknown fields are ignored",
            "executive",
            create,
            tree_request(bt.Node(id=1, debug=bt.DebugNode())) + _varint(1000 << 3) + b"\x01",
            OK,
        ),
    ]


def tree_request_with_id(tree_id: str) -> bytes:
    tree = bt.BehaviorTree(tree_id=tree_id, root=bt.Node(id=1, debug=bt.DebugNode()))
    return ex.CreateOperationRequest(behavior_tree=tree).SerializeToString()


def misc_rows(done: str) -> list[Row]:
    listing = method(EXECUTIVE, "ListOperations")
    evaluate = method(BLACKBOARD, "Evaluate")
    skill = method(SKILL, "ExecuteSkill")
    return [
        Row(
            "ListOperations: unknown page token",
            "executive",
            listing,
            ex.ListOperationsRequest(page_token="nope").SerializeToString(),
            INVALID,
            "page_token",
        ),
        Row(
            "ListOperations: 1 MB page token",
            "executive",
            listing,
            ex.ListOperationsRequest(page_token=MEGABYTE).SerializeToString(),
            INVALID,
            "page_token",
        ),
        Row(
            "ListOperations: negative page size",
            "executive",
            listing,
            ex.ListOperationsRequest(page_size=-1).SerializeToString(),
            INVALID,
            "page_size",
        ),
        Row(
            "ListOperations: page size 2^31-1 (capped)",
            "executive",
            listing,
            ex.ListOperationsRequest(page_size=2**31 - 1).SerializeToString(),
            OK,
        ),
        Row(
            "ListOperations: unknown state 99",
            "executive",
            listing,
            _varint(1 << 3) + _varint(99),
            INVALID,
            "99",
        ),
        Row(
            "Evaluate: bad CEL",
            "executive",
            evaluate,
            bb.EvaluateRequest(operation=done, cel_expression="1 +").SerializeToString(),
            INVALID,
        ),
        Row(
            "Evaluate: empty CEL",
            "executive",
            evaluate,
            bb.EvaluateRequest(operation=done, cel_expression="").SerializeToString(),
            INVALID,
        ),
        Row(
            "Evaluate: 1 MB expression",
            "executive",
            evaluate,
            bb.EvaluateRequest(operation=done, cel_expression=MEGABYTE).SerializeToString(),
            INVALID,
            "limit",
        ),
        Row(
            "Evaluate: 450 nested negations",
            "executive",
            evaluate,
            bb.EvaluateRequest(
                operation=done, cel_expression="!" * 450 + "true"
            ).SerializeToString(),
            INVALID,
            "nest",
        ),
        Row(
            "tree: 1 MB condition",
            "executive",
            method(EXECUTIVE, "CreateOperation"),
            tree_request(cel_condition(MEGABYTE)),
            INVALID,
            r"root\.decorators\.condition\.blackboard\.cel_expression: .*limit",
        ),
        Row(
            "Evaluate: unknown key",
            "executive",
            evaluate,
            bb.EvaluateRequest(operation=done, cel_expression="nokey + 1").SerializeToString(),
            NOT_FOUND,
        ),
        Row(
            "UpdateValue: value without type",
            "executive",
            method(BLACKBOARD, "UpdateValue"),
            bb.UpdateValueRequest(operation=done, key="k2").SerializeToString(),
            INVALID,
        ),
        Row(
            "UpdateValue: corrupt value",
            "executive",
            method(BLACKBOARD, "UpdateValue"),
            bb.UpdateValueRequest(
                operation=done,
                key="k2",
                value=any_pb2.Any(
                    type_url="type.googleapis.com/google.protobuf.Int64Value", value=b"\xff"
                ),
            ).SerializeToString(),
            INVALID,
        ),
        Row(
            "GetSkill: empty id",
            "executive",
            method(REGISTRY, "GetSkill"),
            b"",
            INVALID,
            "id",
        ),
        Row(
            "GetSkill: unknown id",
            "executive",
            method(REGISTRY, "GetSkill"),
            skill_pb2.GetSkillRequest(id="grasp").SerializeToString(),
            NOT_FOUND,
        ),
        Row(
            "GetSkill: 1 MB id",
            "executive",
            method(REGISTRY, "GetSkill"),
            skill_pb2.GetSkillRequest(id=MEGABYTE).SerializeToString(),
            INVALID,
            r"id is 1,048,576 characters; the limit is \d+",
        ),
        Row(
            "RegisterSkillServer: empty address",
            "executive",
            method(REGISTRY, "RegisterSkillServer"),
            b"",
            INVALID,
        ),
        Row(
            "RegisterSkillServer: 1 MB address",
            "executive",
            method(REGISTRY, "RegisterSkillServer"),
            skill_pb2.RegisterSkillServerRequest(address=MEGABYTE).SerializeToString(),
            INVALID,
        ),
        Row(
            "ExecuteSkill: unknown skill",
            "skills",
            skill,
            skill_pb2.ExecuteSkillRequest(skill_id="grasp").SerializeToString(),
            NOT_FOUND,
        ),
        Row(
            "ExecuteSkill: 1 MB skill id",
            "skills",
            skill,
            skill_pb2.ExecuteSkillRequest(skill_id=MEGABYTE).SerializeToString(),
            NOT_FOUND,
        ),
        Row(
            "ExecuteSkill: corrupt parameters",
            "skills",
            skill,
            skill_pb2.ExecuteSkillRequest(
                skill_id="echo",
                parameters=any_pb2.Any(
                    type_url="type.googleapis.com/btexec.examples.v1.EchoParams", value=b"\xff"
                ),
            ).SerializeToString(),
            INVALID,
        ),
        Row(
            "ExecuteSkill: 200 nested Anys",
            "skills",
            skill,
            _field(1, b"echo") + _nested_any(200),
            INVALID,
        ),
        Row(
            "world GetObject: 1 MB name (executive)",
            "executive",
            method(WORLD, "GetObject"),
            world_pb2.GetObjectRequest(name=MEGABYTE).SerializeToString(),
            NOT_FOUND,
        ),
        Row(
            "world GetObject: 1 MB name (standalone)",
            "world",
            method(WORLD, "GetObject"),
            world_pb2.GetObjectRequest(name=MEGABYTE).SerializeToString(),
            NOT_FOUND,
        ),
        Row(
            "world GetObject: unknown name",
            "world",
            method(WORLD, "GetObject"),
            world_pb2.GetObjectRequest(name="unicorn").SerializeToString(),
            NOT_FOUND,
        ),
        Row(
            "health: bad UTF-8 service name",
            "executive",
            method(HEALTH, "Check"),
            _field(1, b"\xff"),
            INVALID,
            "not valid UTF-8",
        ),
    ]


def _nested_any(depth: int) -> bytes:
    raw = b""
    for _ in range(depth):
        raw = _field(1, b"type.googleapis.com/google.protobuf.Any") + _field(2, raw)
    return _field(2, raw)


def nested_struct(depth: int) -> any_pb2.Any:
    """An Any(Value) nesting `depth` ListValues: valid bytes that protobuf cannot decode."""
    raw = struct_pb2.Value(number_value=1).SerializeToString()
    for _ in range(depth):
        raw = _field(6, _field(1, raw))  # Value.list_value > ListValue.values
    return any_pb2.Any(type_url="type.googleapis.com/google.protobuf.Value", value=raw)


REFLECTION = "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo"


def reflection_rows() -> list[Row]:
    expected = r"request is not a valid grpc.reflection.v1alpha.ServerReflectionRequest: "
    return [
        Row(
            f"{target} reflection: {kind}",
            target,
            REFLECTION,
            GARBAGE[kind],
            INVALID,
            expected,
            bidi=True,
        )
        for target in ("executive", "skills", "world")
        for kind in ("truncated varint", "truncated length")
    ]


def page_rows(done: str) -> list[Row]:
    values = method(BLACKBOARD, "ListValues")
    return [
        Row(
            "ListValues: negative page size",
            "executive",
            values,
            bb.ListValuesRequest(operation=done, page_size=-5).SerializeToString(),
            INVALID,
            "page_size",
        ),
        Row(
            "ListValues: page size 2^31-1 (capped)",
            "executive",
            values,
            bb.ListValuesRequest(operation=done, page_size=2**31 - 1).SerializeToString(),
            OK,
        ),
        Row(
            "ListValues: a page token past every key",
            "executive",
            values,
            bb.ListValuesRequest(operation=done, page_token="zzz").SerializeToString(),
            OK,
        ),
        Row(
            "ListOperations: page size 0 (the default)",
            "executive",
            method(EXECUTIVE, "ListOperations"),
            ex.ListOperationsRequest(page_size=0).SerializeToString(),
            OK,
        ),
    ]


def table(done: str) -> list[Row]:
    rows = [
        *reflection_rows(),
        *page_rows(done),
        *garbage_rows("executive", EXECUTIVE, tuple(GARBAGE)),
        *garbage_rows("executive", BLACKBOARD, ("truncated varint", "truncated length")),
        *garbage_rows("executive", REGISTRY, ("truncated varint", "field number 0")),
        *garbage_rows("executive", WORLD, ("truncated length",)),
        *garbage_rows("executive", DIAGNOSTICS, ("truncated varint",)),
        *garbage_rows("executive", HEALTH, ("truncated varint",)),
        *garbage_rows("skills", SKILL, ("truncated varint", "truncated length")),
        *garbage_rows("skills", HEALTH, ("truncated varint",)),
        *garbage_rows("world", WORLD, ("truncated varint",)),
        *garbage_rows("world", HEALTH, ("field number 0",)),
        *garbage_rows("proxy", WORLD, ("field number 0",)),
        *name_rows(done),
        *duration_rows(done),
        *depth_rows(),
        *tree_rows(),
        *misc_rows(done),
    ]
    return [
        Row(
            row.name,
            row.target,
            row.method,
            bb.UpdateValueRequest(
                operation=done, key="deep", value=nested_struct(150)
            ).SerializeToString(),
            row.code,
            row.details,
        )
        if row.name.startswith("depth: deeply nested Struct")
        else row
        for row in rows
    ]


# -- running it ----------------------------------------------------------------


@pytest.fixture(scope="module")
def servers() -> Iterator[Servers]:
    with (
        started(skill_server_argv()) as skills,
        started(executive_argv(skills.address)) as executive,
        started([PYTHON, "-m", "btexec.world", "--listen", "127.0.0.1:0"]) as world,
        started(executive_argv(extra=["--world-address", world.address])) as proxy,
        grpc.insecure_channel(executive.address) as channel,
    ):
        from btexec.v1 import executive_pb2_grpc

        ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
        write = bt.DataNode.CreateOrUpdate(blackboard_key="k", cel_expression="1")
        root = bt.Node(id=1, data=bt.DataNode(create_or_update=write))
        op = ops.CreateOperation(
            ex.CreateOperationRequest(behavior_tree=bt.BehaviorTree(root=root)), timeout=10
        )
        ops.StartOperation(ex.StartOperationRequest(name=op.name), timeout=10)
        assert ops.WaitOperation(ex.WaitOperationRequest(name=op.name), timeout=10).done
        yield Servers(executive, skills, world, proxy, op.name)


def _answer(channel: grpc.Channel, row: Row) -> tuple[Code, str]:
    try:
        if row.bidi:
            list(channel.stream_stream(row.method)(iter([row.payload]), timeout=10))
        elif row.stream:
            list(channel.unary_stream(row.method)(row.payload, timeout=10))
        else:
            channel.unary_unary(row.method)(row.payload, timeout=10)
    except grpc.RpcError as error:
        return error.code(), error.details() or ""  # type: ignore[attr-defined]
    return OK, ""


def _healthy(channel: grpc.Channel) -> bool:
    stub = health_pb2_grpc.HealthStub(channel)
    answer = stub.Check(health_pb2.HealthCheckRequest(), timeout=10)
    return bool(answer.status == health_pb2.HealthCheckResponse.SERVING)


LOGGED_ERROR = re.compile(r"Traceback|\bERROR\b|^E\d{4} ", re.MULTILINE)


def _logged_errors(server: ServerProcess, since: int) -> str:
    return "".join(line for line in server.output[since:] if LOGGED_ERROR.search(line))


def check_row(row: Row, channel: grpc.Channel, server: ServerProcess) -> str:
    """'' when the row got its answer, else what went wrong."""
    since = len(server.output)
    code, details = _answer(channel, row)
    problems = []
    if code != row.code:
        problems.append(f"got {code.name} (expected {row.code.name}): {details[:300]!r}")
    elif row.details and not re.search(row.details, details):
        problems.append(f"details {details[:300]!r} do not match {row.details!r}")
    if len(details) > 1000 or details.count("x" * (QUOTE_ROOM + 1)):
        problems.append(f"details quote too much input ({len(details)} characters)")
    if "\n" in details:
        problems.append("details span lines")
    if not _healthy(channel):
        problems.append("the server is not SERVING afterwards")
    logged = _logged_errors(server, since)
    if logged:
        problems.append(f"the server logged an error: {logged[:300]!r}")
    return "; ".join(problems)


def test_every_hostile_request_gets_its_status_and_the_servers_stay_healthy(
    servers: Servers,
) -> None:
    rows = table(servers.done)
    assert len(rows) >= 150
    assert len({row.name for row in rows}) == len(rows), "row names are unique"
    targets = {
        "executive": servers.executive,
        "skills": servers.skills,
        "world": servers.world,
        "proxy": servers.proxy,
    }
    channels = {name: grpc.insecure_channel(server.address) for name, server in targets.items()}
    loop_lag_max_sync(servers.executive.address, reset=True)
    try:
        failures = []
        for row in rows:
            problem = check_row(row, channels[row.target], targets[row.target])
            if problem:
                failures.append(f"{row.name}: {problem}")
    finally:
        for channel in channels.values():
            channel.close()
    loop = loop_figures_sync(servers.executive.address)
    print(f"{len(rows)} hostile rows, {len(failures)} failed; {loop}")
    assert not failures, f"{len(failures)} of {len(rows)} rows failed:\n" + "\n".join(failures)
    for server in targets.values():  # anything logged after the last row's check
        assert not _logged_errors(server, 0), _logged_errors(server, 0)[:2000]
    assert loop.hold <= LOOP_LAG_LIMIT, loop

"""Owned operations and the audit, with real processes and certificates from `btexec dev-certs`.

Two operators (the kit's dev-operator, "alice" here, and bob, added to the token file), a
viewer and an admin call a TLS executive keeping its record in SQLite.
"""

from __future__ import annotations

import json
import secrets
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import grpc
import pytest
from btexec.server.security.tokens import token_digest
from btexec.v1 import (
    audit_pb2,
    audit_pb2_grpc,
    blackboard_pb2,
    blackboard_pb2_grpc,
    executive_pb2_grpc,
    skill_pb2,
    skill_pb2_grpc,
)
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from google.longrunning import operations_pb2
from google.protobuf import any_pb2, wrappers_pb2

from tests.security.conftest import Kit, bearer, cli
from tests.support.processes import (
    ServerProcess,
    executive_argv,
    skill_server_argv,
    started,
)
from tests.surfaces.cli_support import sleep_tree

ALICE = "dev-operator"  # the kit's operator
OWNER_RULE = "may control only its own (admin may control any)"


@dataclass(frozen=True)
class People:
    """Everyone's token, by principal name, and the token file naming them."""

    tokens: dict[str, str]
    file: Path


@pytest.fixture(scope="module")
def people(kit: Kit, tmp_path_factory: pytest.TempPathFactory) -> People:
    bob = secrets.token_urlsafe(32)
    file = tmp_path_factory.mktemp("people") / "tokens"
    file.write_text(kit.read("tokens").decode() + f"operator bob {token_digest(bob)}\n")
    tokens = {
        ALICE: kit.tokens["operator"],
        "bob": bob,
        "dev-admin": kit.tokens["admin"],
        "dev-viewer": kit.tokens["viewer"],
    }
    return People(tokens, file)


@pytest.fixture(scope="module")
def skill_server() -> Iterator[ServerProcess]:
    with started(skill_server_argv()) as server:
        yield server


def executive_flags(kit: Kit, people: People, db: Path) -> list[str]:
    return ["--no-world", "--db", str(db), *kit.server_flags(), "--tokens", str(people.file)]


@pytest.fixture(scope="module")
def executive(
    kit: Kit, people: People, skill_server: ServerProcess, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[ServerProcess]:
    db = tmp_path_factory.mktemp("record") / "record.db"
    argv = executive_argv(skill_server.address, extra=executive_flags(kit, people, db))
    with started(argv) as server:
        yield server


class Caller:
    """One principal's stubs on a TLS channel."""

    def __init__(self, kit: Kit, address: str, token: str | None) -> None:
        self.channel = kit.channel(address)
        self.metadata = bearer(token) if token else []
        self.executive = executive_pb2_grpc.ExecutiveServiceStub(self.channel)
        self.blackboard = blackboard_pb2_grpc.BlackboardServiceStub(self.channel)
        self.audit = audit_pb2_grpc.AuditServiceStub(self.channel)

    def call(self, method: Any, request: Any) -> Any:
        return method(request, metadata=self.metadata, timeout=10)

    def refused(self, method: Any, request: Any) -> grpc.RpcError:
        with pytest.raises(grpc.RpcError) as error:
            self.call(method, request)
        return error.value

    def create(self, seconds: float = 60.0, start: bool = True) -> str:
        created = self.call(
            self.executive.CreateOperation,
            ex.CreateOperationRequest(behavior_tree=sleep_tree(seconds)),
        )
        if start:
            self.call(self.executive.StartOperation, ex.StartOperationRequest(name=created.name))
        return str(created.name)

    def metadata_of(self, name: str) -> ex.RunMetadata:
        operation: operations_pb2.Operation = self.call(
            self.executive.GetOperation, ex.GetOperationRequest(name=name)
        )
        meta = ex.RunMetadata()
        operation.metadata.Unpack(meta)
        return meta

    def close(self) -> None:
        self.channel.close()


@pytest.fixture
def callers(kit: Kit, people: People, executive: ServerProcess) -> Iterator[dict[str, Caller]]:
    made = {name: Caller(kit, executive.address, token) for name, token in people.tokens.items()}
    made["nobody"] = Caller(kit, executive.address, None)
    yield made
    for caller in made.values():
        caller.close()


def _value(text: str) -> any_pb2.Any:
    packed = any_pb2.Any()
    packed.Pack(wrappers_pb2.StringValue(value=text))
    return packed


def test_operator_b_cannot_control_operator_a_operation_while_admin_can(
    callers: dict[str, Caller],
) -> None:
    alice, bob, admin = callers[ALICE], callers["bob"], callers["dev-admin"]
    name = alice.create()
    assert alice.metadata_of(name).creator == ALICE
    e = alice.executive
    b = alice.blackboard
    update = blackboard_pb2.UpdateValueRequest(operation=name, key="k", value=_value("a"))
    delete_value = blackboard_pb2.DeleteValueRequest(operation=name, key="k")
    tree_id = alice.metadata_of(name).behavior_tree.tree_id
    point = bt.Breakpoint(tree_id=tree_id, node_id=1, type=bt.BREAKPOINT_TYPE_AFTER)
    disable = ex.SetNodeExecutionSettingsRequest(
        name=name,
        tree_id=tree_id,
        node_id=1,
        execution_settings=bt.ExecutionSettings(mode=bt.ExecutionSettings.MODE_DISABLED),
    )
    e_bob = bob.executive
    alice.call(b.UpdateValue, update)  # the owner writes its blackboard
    alice.call(e.CreateBreakpoint, ex.CreateBreakpointRequest(name=name, breakpoint=point))
    refusals = [
        bob.refused(bob.executive.CancelOperation, ex.CancelOperationRequest(name=name)),
        bob.refused(bob.executive.SuspendOperation, ex.SuspendOperationRequest(name=name)),
        bob.refused(bob.executive.StartOperation, ex.StartOperationRequest(name=name)),
        bob.refused(bob.executive.DeleteOperation, ex.DeleteOperationRequest(name=name)),
        bob.refused(bob.blackboard.UpdateValue, update),
        bob.refused(bob.blackboard.DeleteValue, delete_value),
        bob.refused(
            e_bob.CreateBreakpoint, ex.CreateBreakpointRequest(name=name, breakpoint=point)
        ),
        bob.refused(e_bob.DeleteAllBreakpoints, ex.DeleteAllBreakpointsRequest(name=name)),
        bob.refused(e_bob.SetNodeExecutionSettings, disable),
    ]
    expected = f"{name} belongs to {ALICE}; operator bob {OWNER_RULE}"
    for refusal in refusals:
        assert refusal.code() == grpc.StatusCode.PERMISSION_DENIED
        assert refusal.details() == expected
    # Reads stay open to every role, the other operator's included.
    assert bob.metadata_of(name).state == ex.OPERATION_STATE_RUNNING
    got = bob.call(bob.blackboard.GetValue, blackboard_pb2.GetValueRequest(operation=name, key="k"))
    assert got.value == _value("a")
    # The owner suspends and resumes; admin writes, cancels and deletes anyone's.
    alice.call(e.SuspendOperation, ex.SuspendOperationRequest(name=name))
    alice.call(e.ResumeOperation, ex.ResumeOperationRequest(name=name))
    admin.call(admin.blackboard.UpdateValue, update)
    admin.call(admin.blackboard.DeleteValue, delete_value)
    admin.call(admin.executive.CancelOperation, ex.CancelOperationRequest(name=name))
    admin.call(admin.executive.WaitOperation, ex.WaitOperationRequest(name=name))
    assert admin.metadata_of(name).state == ex.OPERATION_STATE_CANCELED
    denied = bob.refused(bob.executive.DeleteOperation, ex.DeleteOperationRequest(name=name))
    assert denied.code() == grpc.StatusCode.PERMISSION_DENIED
    admin.call(admin.executive.DeleteOperation, ex.DeleteOperationRequest(name=name))
    gone = admin.refused(admin.executive.GetOperation, ex.GetOperationRequest(name=name))
    assert gone.code() == grpc.StatusCode.NOT_FOUND


def test_viewer_controls_nothing(callers: dict[str, Caller]) -> None:
    name = callers[ALICE].create()
    viewer = callers["dev-viewer"]
    refused = viewer.refused(viewer.executive.CancelOperation, ex.CancelOperationRequest(name=name))
    assert refused.code() == grpc.StatusCode.PERMISSION_DENIED
    assert "needs the operator role" in (refused.details() or "")
    callers[ALICE].call(
        callers[ALICE].executive.CancelOperation, ex.CancelOperationRequest(name=name)
    )


def _cli(kit: Kit, executive: ServerProcess, token: str, *args: str) -> list[dict[str, Any]]:
    env = {"BTEXEC_CA_CERT": kit.path("ca.pem"), "BTEXEC_TOKEN": token}
    done = cli([*args, "--address", executive.address, "--json"], env=env)  # in-process
    assert done.returncode == 0, done.stderr
    return [json.loads(line) for line in done.stdout.splitlines()]


def test_ops_shows_creators_and_mine_filters(
    callers: dict[str, Caller], kit: Kit, people: People, executive: ServerProcess
) -> None:
    mine = callers["bob"].create(start=False)
    theirs = callers[ALICE].create(start=False)
    assert callers["dev-viewer"].metadata_of(mine).creator == "bob"
    everyone = _cli(kit, executive, people.tokens["dev-viewer"], "ops")
    creators = {row["operation"]: row["creator"] for row in everyone}
    assert creators[mine] == "bob" and creators[theirs] == ALICE
    bobs = _cli(kit, executive, people.tokens["bob"], "ops", "--mine")
    assert mine in {row["operation"] for row in bobs}
    assert {row["creator"] for row in bobs} == {"bob"}
    alices = _cli(kit, executive, people.tokens["bob"], "ops", "--creator", ALICE)
    assert theirs in {row["operation"] for row in alices}
    assert {row["creator"] for row in alices} == {ALICE}
    listed = callers["bob"].call(
        callers["bob"].executive.ListOperations, ex.ListOperationsRequest(mine=True)
    )
    assert mine in {operation.name for operation in listed.operations}
    assert theirs not in {operation.name for operation in listed.operations}


def _audit(caller: Caller, principal: str = "") -> list[audit_pb2.AuditEntry]:
    request = audit_pb2.ListAuditEntriesRequest(principal=principal, page_size=1000)
    return list(caller.call(caller.audit.ListAuditEntries, request).entries)


def _has(
    entries: list[audit_pb2.AuditEntry], principal: str, rpc: str, code: str, operation: str = ""
) -> bool:
    return any(
        e.principal == principal
        and e.rpc == f"/btexec.v1.{rpc}"
        and e.code_name == code
        and (not operation or e.operation == operation)
        for e in entries
    )


def test_the_audit_lists_refused_and_accepted_calls_with_their_principals(
    callers: dict[str, Caller], kit: Kit, people: People, executive: ServerProcess
) -> None:
    alice, bob, admin, nobody = (
        callers[ALICE],
        callers["bob"],
        callers["dev-admin"],
        callers["nobody"],
    )
    name = alice.create()
    cancel = ex.CancelOperationRequest(name=name)
    assert nobody.refused(nobody.executive.CancelOperation, cancel).code() == (
        grpc.StatusCode.UNAUTHENTICATED
    )
    viewer = callers["dev-viewer"]
    viewer.refused(viewer.executive.CancelOperation, cancel)
    bob.refused(bob.executive.CancelOperation, cancel)
    alice.call(alice.executive.CancelOperation, cancel)
    outside = skill_pb2.RegisterSkillServerRequest(address="192.0.2.1:1")  # not allowlisted
    for caller in (alice, admin):
        registry = skill_pb2_grpc.SkillRegistryStub(caller.channel)
        denied_registration = caller.refused(registry.RegisterSkillServer, outside)
        assert denied_registration.code() == grpc.StatusCode.PERMISSION_DENIED
    entries = _audit(admin)
    registrations = [e for e in entries if e.rpc.endswith("/RegisterSkillServer")]
    assert {(e.principal, e.code_name) for e in registrations} >= {
        (ALICE, "PERMISSION_DENIED"),
        ("dev-admin", "PERMISSION_DENIED"),
    }
    assert _has(entries, ALICE, "ExecutiveService/CreateOperation", "OK", name)
    assert _has(entries, ALICE, "ExecutiveService/StartOperation", "OK", name)
    assert _has(
        entries, "unauthenticated", "ExecutiveService/CancelOperation", "UNAUTHENTICATED", name
    )
    assert _has(
        entries, "dev-viewer", "ExecutiveService/CancelOperation", "PERMISSION_DENIED", name
    )
    assert _has(entries, "bob", "ExecutiveService/CancelOperation", "PERMISSION_DENIED", name)
    assert _has(entries, ALICE, "ExecutiveService/CancelOperation", "OK", name)
    refused = next(e for e in entries if e.principal == "bob" and e.operation == name)
    assert OWNER_RULE in refused.message and refused.role == "operator"
    # Reads are not audited; the audit itself is admin's.
    assert not any(e.rpc.endswith(("GetOperation", "ListOperations")) for e in entries)
    denied = bob.refused(bob.audit.ListAuditEntries, audit_pb2.ListAuditEntriesRequest())
    assert denied.code() == grpc.StatusCode.PERMISSION_DENIED
    # The CLI: one principal's calls, and --since.
    rows = _cli(kit, executive, people.tokens["dev-admin"], "audit", "--principal", "bob")
    assert rows and {row["principal"] for row in rows} == {"bob"}
    assert any(row["rpc"] == "CancelOperation" and OWNER_RULE in row["outcome"] for row in rows)
    assert _cli(kit, executive, people.tokens["dev-admin"], "audit", "--since", "2099-01-01") == []
    assert len(_cli(kit, executive, people.tokens["dev-admin"], "audit", "--since", "1h")) >= 6


def test_the_audit_survives_a_restart_and_no_token_is_kept_or_logged(
    kit: Kit, people: People, skill_server: ServerProcess, tmp_path: Path
) -> None:
    db = tmp_path / "record.db"
    garbage = "not-a-real-token-" + secrets.token_urlsafe(16)
    argv = executive_argv(skill_server.address, extra=executive_flags(kit, people, db))
    env = {"BTEXEC_LOG": "DEBUG", "GRPC_VERBOSITY": "debug"}  # every level's lines
    with started(argv, env=env) as server:
        alice = Caller(kit, server.address, people.tokens[ALICE])
        stranger = Caller(kit, server.address, garbage)
        name = alice.create(start=False)
        stranger.refused(stranger.executive.DeleteOperation, ex.DeleteOperationRequest(name=name))
        alice.close()
        stranger.close()
        first_log = "".join(server.output)
    with started(argv, env=env) as server:
        admin = Caller(kit, server.address, people.tokens["dev-admin"])
        entries = _audit(admin)
        assert admin.metadata_of(name).creator == ALICE  # reloaded with its creator
        admin.close()
        second_log = "".join(server.output)
    assert _has(entries, ALICE, "ExecutiveService/CreateOperation", "OK", name)
    assert _has(
        entries, "unauthenticated", "ExecutiveService/DeleteOperation", "UNAUTHENTICATED", name
    )
    kept = b"".join(path.read_bytes() for path in tmp_path.iterdir() if path.is_file())
    for token in [*people.tokens.values(), garbage]:
        assert token.encode() not in kept
        assert token not in first_log and token not in second_log
        assert all(token not in str(entry) for entry in entries)

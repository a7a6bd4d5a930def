"""Robot skills against a TLS executive with tokens: the world calls carry TLS and a token.

The executive serves its world in-process on its TLS port and requires tokens; robot.py
reaches it with --world-tls-ca and its own principal's token (--world-token-file), and
accepts ExecuteSkill only with the executive's shared token (--executive-token-hash).
"""

from __future__ import annotations

from collections.abc import Iterator

import grpc
import pytest
from btexec.client import BT, ExecutionFailed, connect

from tests.security.conftest import Kit
from tests.support.processes import PYTHON, REPO, ServerProcess, executive_argv, started

ROBOT = str(REPO / "examples" / "skills" / "robot.py")


def robot_argv(kit: Kit, *world: str) -> list[str]:
    return [
        PYTHON,
        ROBOT,
        "--listen",
        "127.0.0.1:0",
        *kit.server_flags(),
        "--executive-token-hash",
        kit.path("executive.token.sha256"),
        *world,
    ]


def secure_executive_argv(kit: Kit, robot: str) -> list[str]:
    extra = [
        *kit.server_flags(),
        "--tokens",
        kit.path("tokens"),
        "--skill-tls-ca",
        kit.path("ca.pem"),
        "--skill-token-file",
        kit.path("executive.token"),
    ]
    return executive_argv(robot, extra=extra)


@pytest.fixture(scope="module")
def robot(kit: Kit) -> Iterator[ServerProcess]:
    world = ["--world-tls-ca", kit.path("ca.pem"), "--world-token-file", kit.path("skills.token")]
    with started(robot_argv(kit, *world)) as server:
        yield server


def test_a_robot_task_runs_against_a_tls_executive_with_tokens(
    kit: Kit, robot: ServerProcess
) -> None:
    with started(secure_executive_argv(kit, robot.address), ready_timeout=60) as executive:
        solution = connect(
            executive.address, token=kit.tokens["operator"], ca_cert=kit.path("ca.pem")
        )
        skills = solution.skills
        inputs = skills.dio_read_input(return_value_key="inputs")
        tree = BT.Sequence(
            [
                BT.Task(inputs, name="read inputs"),
                BT.Task(skills.enable_motion(clear_faults=True), name="enable"),
                BT.Task(skills.move_joints(named_pose="survey"), name="survey"),
            ]
        )
        operation = solution.executive.run(tree, timeout=120)
        assert len(operation.get_value(inputs.result)) > 0


def test_robot_skills_without_world_credentials_fail_naming_the_refusal(kit: Kit) -> None:
    """The same skill server without --world-token-file: its world calls are refused."""
    with (
        started(robot_argv(kit, "--world-tls-ca", kit.path("ca.pem"))) as bare,
        started(secure_executive_argv(kit, bare.address), ready_timeout=60) as executive,
    ):
        solution = connect(
            executive.address, token=kit.tokens["operator"], ca_cert=kit.path("ca.pem")
        )
        with pytest.raises(ExecutionFailed) as failed:
            solution.executive.run(solution.skills.dio_read_input(), timeout=60)
        assert "UNAUTHENTICATED" in str(failed.value), str(failed.value)


def test_a_world_token_is_never_sent_in_plaintext_off_loopback(kit: Kit) -> None:
    """A skill server with a world token but no --world-tls-ca refuses to dial a
    non-loopback plaintext world (the call fails; nothing is sent)."""
    import asyncio

    from btexec.skills import SkillContext, SkillError
    from btexec.skills import world_client as wc

    wc.configure(wc.WorldAccess(token="secret-token"))
    try:

        async def dial() -> None:
            wc.world_for(SkillContext(world_address="192.0.2.1:50051"))

        with pytest.raises(SkillError) as raised:
            asyncio.run(dial())
        assert "--world-tls-ca" in raised.value.message
        assert "secret-token" not in raised.value.message
    finally:
        wc.configure(wc.WorldAccess())


def test_the_robot_skill_server_refuses_direct_calls_without_the_executive_token(
    kit: Kit, robot: ServerProcess
) -> None:
    from btexec.v1 import skill_pb2, skill_pb2_grpc

    with kit.channel(robot.address) as channel:
        stub = skill_pb2_grpc.SkillServiceStub(channel)
        request = skill_pb2.ExecuteSkillRequest(skill_id="dio_read_input")
        for metadata in ((), (("authorization", f"Bearer {kit.tokens['admin']}"),)):
            with pytest.raises(grpc.RpcError) as refused:
                stub.ExecuteSkill(request, metadata=metadata, timeout=10)
            assert refused.value.code() == grpc.StatusCode.UNAUTHENTICATED
        described = stub.DescribeSkills(skill_pb2.DescribeSkillsRequest(), timeout=10)
        assert any(s.id == "dio_read_input" for s in described.skills)

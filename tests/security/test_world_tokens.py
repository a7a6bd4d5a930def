"""The standalone world with --tokens: only principals of its token file may call it.

The world's token file (written here from the dev kit's tokens) names the executive as admin
(it forwards world calls for callers whose roles it has already checked; --world-token-file),
the robot skill server as operator (its --world-token-file) and a viewer. Every process is
real: a TLS world, a TLS executive with tokens, robot.py.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from btexec.client import BT, connect
from btexec.skills.tokens import Principal, load_tokens, token_digest
from btexec.v1 import world_pb2 as pb
from btexec.v1 import world_pb2_grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

from tests.security.conftest import Kit, bearer, run
from tests.security.test_robot_world_tls import robot_argv
from tests.support.processes import PYTHON, ServerProcess, executive_argv, started

WORLD = [PYTHON, "-m", "btexec.world", "--listen", "127.0.0.1:0"]


def _world_tokens(kit: Kit, path: Path, viewer: bool = True) -> Path:
    executive = kit.read("executive.token").decode().strip()
    skills = kit.read("skills.token").decode().strip()
    lines = [
        f"admin btexec-executive {token_digest(executive)}",
        f"operator dev-skills {token_digest(skills)}",
    ]
    if viewer:
        lines.append(f"viewer cell-viewer {token_digest(kit.tokens['viewer'])}")
    path.write_text("# the world's principals\n" + "\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def world_token_file(kit: Kit, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _world_tokens(kit, tmp_path_factory.mktemp("world") / "world.tokens")


@pytest.fixture(scope="module")
def world(kit: Kit, world_token_file: Path) -> Iterator[ServerProcess]:
    argv = [*WORLD, *kit.server_flags(), "--tokens", str(world_token_file)]
    with started(argv) as server:
        yield server


def _info(kit: Kit, address: str, metadata: tuple[tuple[str, str], ...] = ()) -> pb.WorldInfo:
    with kit.channel(address) as channel:
        stub = world_pb2_grpc.WorldServiceStub(channel)
        reply: pb.WorldInfo = stub.GetWorldInfo(
            pb.GetWorldInfoRequest(), metadata=metadata, timeout=10
        )
        return reply


@pytest.mark.parametrize(
    ("token", "reason"),
    [("", "a valid token is required"), ("not-a-token", "the token is not valid")],
)
def test_a_call_without_a_valid_token_is_unauthenticated(
    kit: Kit, world: ServerProcess, token: str, reason: str
) -> None:
    with pytest.raises(grpc.RpcError) as refused:
        _info(kit, world.address, bearer(token) if token else ())
    assert refused.value.code() == grpc.StatusCode.UNAUTHENTICATED
    assert reason in (refused.value.details() or "")
    # The executive's token file is not the world's: its admin token is unknown here.
    with pytest.raises(grpc.RpcError) as foreign:
        _info(kit, world.address, bearer(kit.tokens["admin"]))
    assert foreign.value.code() == grpc.StatusCode.UNAUTHENTICATED


def test_roles_on_the_world_read_move_and_reset(kit: Kit, world: ServerProcess) -> None:
    viewer = bearer(kit.tokens["viewer"])
    skills = bearer(kit.read("skills.token").decode().strip())
    assert _info(kit, world.address, viewer) is not None
    with kit.channel(world.address) as channel:
        stub = world_pb2_grpc.WorldServiceStub(channel)
        with pytest.raises(grpc.RpcError) as denied:
            stub.SetMotionEnabled(pb.SetMotionEnabledRequest(enabled=True), metadata=viewer)
        assert denied.value.code() == grpc.StatusCode.PERMISSION_DENIED
        assert "needs the operator role; cell-viewer is viewer" in (denied.value.details() or "")
        stub.SetMotionEnabled(pb.SetMotionEnabledRequest(enabled=True), metadata=skills)
        with pytest.raises(grpc.RpcError) as reset:
            stub.Reset(pb.ResetRequest(), metadata=skills, timeout=10)
        assert reset.value.code() == grpc.StatusCode.PERMISSION_DENIED
        assert "Reset needs the admin role" in (reset.value.details() or "")
        # Health stays open: probes carry no token.
        health = health_pb2_grpc.HealthStub(channel)
        status = health.Check(health_pb2.HealthCheckRequest(), timeout=10).status
        assert status == health_pb2.HealthCheckResponse.SERVING


def _secure_executive(kit: Kit, world: str, *extra: str) -> list[str]:
    flags = [
        "--world-address",
        world,
        *kit.server_flags(),
        "--tokens",
        kit.path("tokens"),
        "--skill-tls-ca",
        kit.path("ca.pem"),
        "--skill-token-file",
        kit.path("executive.token"),
        *extra,
    ]
    return flags


def test_the_executive_and_a_robot_skill_server_reach_the_world_with_their_tokens(
    kit: Kit, world: ServerProcess
) -> None:
    skill_world = ["--world-tls-ca", kit.path("ca.pem")]
    skill_world += ["--world-token-file", kit.path("skills.token")]
    extra = _secure_executive(kit, world.address, "--world-token-file", kit.path("executive.token"))
    with (
        started(robot_argv(kit, *skill_world)) as robot,
        started(executive_argv(robot.address, extra=extra), ready_timeout=60) as executive,
    ):
        # Through the proxy: the caller's own token is checked by the executive, the world
        # sees the executive's token (an admin there, so an admin caller may Reset).
        operator = bearer(kit.tokens["operator"])
        assert _info(kit, executive.address, operator) is not None
        with kit.channel(executive.address) as channel:
            stub = world_pb2_grpc.WorldServiceStub(channel)
            with pytest.raises(grpc.RpcError) as denied:
                stub.Reset(pb.ResetRequest(), metadata=operator, timeout=10)
            assert denied.value.code() == grpc.StatusCode.PERMISSION_DENIED
            stub.Reset(pb.ResetRequest(), metadata=bearer(kit.tokens["admin"]), timeout=30)
        # The robot skill server calls the world directly with its own (operator) token.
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


def test_the_proxy_without_a_world_token_is_refused_by_the_world(
    kit: Kit, world: ServerProcess
) -> None:
    """Without --world-token-file the executive's forwarded calls carry no token: the
    world's refusal comes back to the caller unchanged, naming the reason."""
    with started(executive_argv(extra=_secure_executive(kit, world.address))) as executive:
        with pytest.raises(grpc.RpcError) as refused:
            _info(kit, executive.address, bearer(kit.tokens["admin"]))
        assert refused.value.code() == grpc.StatusCode.UNAUTHENTICATED
        assert "a valid token is required" in (refused.value.details() or "")


def test_sighup_rereads_the_world_tokens(kit: Kit, tmp_path: Path) -> None:
    """Revoking the viewer in the file and sending SIGHUP refuses it from then on."""
    path = _world_tokens(kit, tmp_path / "world.tokens")
    viewer = bearer(kit.tokens["viewer"])
    with started([*WORLD, *kit.server_flags(), "--tokens", str(path)]) as world:
        assert _info(kit, world.address, viewer) is not None
        _world_tokens(kit, path, viewer=False)
        world.process.send_signal(signal.SIGHUP)
        # The reload is logged; wait for that line, not for a time.
        _wait_for_line(world, "SIGHUP: tokens reloaded, 2 principals")
        with pytest.raises(grpc.RpcError) as revoked:
            _info(kit, world.address, viewer)
        assert revoked.value.code() == grpc.StatusCode.UNAUTHENTICATED


def _wait_for_line(server: ServerProcess, text: str, timeout: float = 30) -> None:
    """Until the server printed `text` (its output is pumped by a thread), or fail."""
    deadline = time.monotonic() + timeout
    while not any(text in line for line in server.output):
        if server.process.poll() is not None or time.monotonic() > deadline:
            raise AssertionError(f"no {text!r} in:\n{''.join(server.output)}")
        time.sleep(0.05)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "--tokens {path}: cannot read"),
        ("admin someone not-a-hash\n", "{path}:1: the third field must be 64 hex digits"),
        ("root someone " + "0" * 64 + "\n", "{path}:1: unknown role 'root'"),
    ],
)
def test_a_bad_token_file_is_one_line_and_exit_2(
    kit: Kit, tmp_path: Path, content: str | None, message: str
) -> None:
    path = tmp_path / "world.tokens"
    if content is not None:
        path.write_text(content)
    done = run([*WORLD, *kit.server_flags(), "--tokens", str(path)])
    assert done.returncode == 2, done.stderr
    # pybullet's own import banner aside ("pybullet build time: ..."), one line, no traceback.
    lines = [line for line in done.stderr.splitlines() if not line.startswith("pybullet build")]
    assert len(lines) == 1, done.stderr
    assert lines[0].startswith("python -m btexec.world: ")
    assert message.format(path=path) in lines[0]
    # The environment variable is the same setting.
    by_env = run([*WORLD, *kit.server_flags()], env={"BTEXEC_WORLD_TOKENS": str(path)})
    assert by_env.returncode == 2 and message.format(path=path) in by_env.stderr


def test_the_executive_world_token_needs_tls(kit: Kit) -> None:
    done = run(
        [
            *executive_argv(),
            "--world-address",
            "127.0.0.1:1",
            "--world-token-file",
            kit.path("executive.token"),
        ]
    )
    assert done.returncode == 2
    assert "--world-token-file needs --skill-tls-ca" in done.stderr


def test_dev_certs_writes_the_world_token_file(kit: Kit) -> None:
    """`btexec dev-certs` writes world.tokens: the executive admin, the skill servers operator,
    no one else (the executive's users are not the world's)."""
    table = load_tokens(kit.path("world.tokens"))
    assert len(table) == 2
    executive = kit.read("executive.token").decode().strip()
    skills = kit.read("skills.token").decode().strip()
    assert table.lookup(executive) == Principal("btexec-executive", "admin")
    assert table.lookup(skills) == Principal("dev-skills", "operator")
    assert table.lookup(kit.tokens["admin"]) is None
    assert executive not in kit.read("world.tokens").decode()

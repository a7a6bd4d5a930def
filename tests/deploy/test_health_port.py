"""The health-only port (`--health-port`) of the executive, a skill server and the world, as
real processes over TLS with the dev kit: it answers grpc.health.v1 in plaintext with no
token, the same status as the TLS port (per service name, and NOT_SERVING once stopping),
refuses every other service (UNIMPLEMENTED), while the main port still needs TLS (and the
executive's calls a token). Bad flag values are one line and exit 2.
"""

from __future__ import annotations

import re
import subprocess
from collections.abc import Iterator
from pathlib import Path

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc

from tests.security.conftest import Kit, bearer, write_kit
from tests.support.postgres import free_port
from tests.support.processes import BTEXEC, PYTHON, REPO, ServerProcess, started

pytestmark = pytest.mark.timeout(180)

SERVING = health_pb2.HealthCheckResponse.SERVING
NOT_SERVING = health_pb2.HealthCheckResponse.NOT_SERVING
SKILL = "btexec.v1.SkillService"
EXECUTIVE = "btexec.v1.ExecutiveService"
WORLD = "btexec.v1.WorldService"
# A method of every service the three servers have besides health, by the server's name.
OTHER_METHODS = {
    "skills": [f"/{SKILL}/DescribeSkills"],
    "executive": [f"/{EXECUTIVE}/ListOperations", f"/{WORLD}/GetWorldInfo"],
    "world": [f"/{WORLD}/GetWorldInfo"],
}
REFLECTION = [
    "/grpc.reflection.v1alpha.ServerReflection/ServerReflectionInfo",
    "/grpc.reflection.v1.ServerReflection/ServerReflectionInfo",
]
SERVICES = {"skills": SKILL, "executive": EXECUTIVE, "world": WORLD}


@pytest.fixture(scope="module")
def kit(tmp_path_factory: pytest.TempPathFactory) -> Kit:
    return write_kit(tmp_path_factory.mktemp("kit") / "dev")


def argv(name: str, kit: Kit, *extra: str) -> list[str]:
    tls = kit.server_flags()
    if name == "skills":
        script = str(REPO / "examples" / "skills" / "basic.py")
        return [PYTHON, script, "--listen", "127.0.0.1:0", *tls, *extra]
    if name == "world":
        return [PYTHON, "-m", "btexec.world", "--listen", "127.0.0.1:0", *tls, *extra]
    return [BTEXEC, "serve", "--listen", "127.0.0.1:0", "--db", ":memory:",
            "--tokens", kit.path("tokens"), *tls, *extra]  # fmt: skip


def health_address(server: ServerProcess) -> str:
    """The health port's address: printed before the "listening on" line, so it is there."""
    (line,) = [line for line in server.output if line.startswith("health port ")]
    return line.split()[-1]


@pytest.fixture(scope="module", params=["skills", "executive", "world"])
def server(request: pytest.FixtureRequest, kit: Kit) -> Iterator[tuple[str, ServerProcess]]:
    with started(argv(request.param, kit, "--health-port", "0"), ready_timeout=90) as running:
        yield request.param, running


def check(channel: grpc.Channel, service: str = "", token: str = "") -> object:
    """The status of `service`, or the status code of the refusal."""
    try:
        answer = health_pb2_grpc.HealthStub(channel).Check(
            health_pb2.HealthCheckRequest(service=service),
            timeout=30,
            metadata=bearer(token) if token else None,
        )
    except grpc.RpcError as error:
        return error.code()
    return answer.status


def test_the_health_port_answers_in_plaintext_what_the_tls_port_answers(
    server: tuple[str, ServerProcess], kit: Kit
) -> None:
    name, running = server
    with (
        grpc.insecure_channel(health_address(running)) as plain,
        kit.channel(running.address) as tls,
    ):
        for service in ("", SERVICES[name], "btexec.v1.NoSuchService"):
            assert check(plain, service) == check(tls, service), (name, service)
        assert check(plain) == SERVING
        assert check(plain, "btexec.v1.NoSuchService") == grpc.StatusCode.NOT_FOUND


def test_the_health_port_serves_nothing_else(server: tuple[str, ServerProcess], kit: Kit) -> None:
    name, running = server
    with (
        grpc.insecure_channel(health_address(running)) as plain,
        kit.channel(running.address) as tls,
    ):
        for method in [*OTHER_METHODS[name], *REFLECTION]:
            call: grpc.UnaryUnaryMultiCallable[bytes, bytes] = plain.unary_unary(method)
            with pytest.raises(grpc.RpcError) as refused:
                call(b"", timeout=30)
            assert refused.value.code() == grpc.StatusCode.UNIMPLEMENTED, (name, method)
        # ...though the TLS port serves them (reflection is there on every server).
        stream: grpc.StreamStreamMultiCallable[bytes, bytes] = tls.stream_stream(REFLECTION[0])
        viewer = bearer(kit.tokens["viewer"])  # the executive's reflection needs a token
        answers = stream(iter([b"\x3a\x00"]), timeout=30, metadata=viewer)  # list_services
        assert next(iter(answers)), name


def test_the_main_port_still_needs_tls_and_tokens(
    server: tuple[str, ServerProcess], kit: Kit
) -> None:
    name, running = server
    with grpc.insecure_channel(running.address) as plain:
        assert check(plain) == grpc.StatusCode.UNAVAILABLE, name
    if name == "executive":
        with kit.channel(running.address) as tls:
            call: grpc.UnaryUnaryMultiCallable[bytes, bytes] = tls.unary_unary(
                OTHER_METHODS[name][0]
            )
            with pytest.raises(grpc.RpcError) as refused:
                call(b"", timeout=30)
            assert refused.value.code() == grpc.StatusCode.UNAUTHENTICATED
            assert call(b"", timeout=30, metadata=bearer(kit.tokens["viewer"])) is not None
    # Health itself on the TLS port needs no token, and the health port refuses TLS.
    with kit.channel(health_address(running)) as tls_to_health:
        assert check(tls_to_health) == grpc.StatusCode.UNAVAILABLE, name


@pytest.mark.parametrize("name", ["skills", "executive", "world"])
def test_both_ports_turn_not_serving_together_when_the_server_stops(name: str, kit: Kit) -> None:
    """A Watch on each port sees SERVING, then (after SIGTERM) NOT_SERVING: the kubelet's
    readiness probe on the health port drops as the TLS port's health does."""
    with started(argv(name, kit, "--health-port", "0"), ready_timeout=90) as running:
        request = health_pb2.HealthCheckRequest()
        with (
            grpc.insecure_channel(health_address(running)) as plain,
            kit.channel(running.address) as tls,
        ):
            watches = [
                iter(health_pb2_grpc.HealthStub(channel).Watch(request, timeout=60))
                for channel in (plain, tls)
            ]
            assert [next(w).status for w in watches] == [SERVING, SERVING], name
            running.process.terminate()
            assert [next(w).status for w in watches] == [NOT_SERVING, NOT_SERVING], name
            assert running.process.wait(30) == 0, running.output


@pytest.mark.parametrize("name", ["skills", "executive", "world"])
def test_a_fixed_health_port_and_an_address(name: str, kit: Kit) -> None:
    """--health-port N binds N (where a probe looks), --health-address the host given."""
    port = free_port()
    extra = ("--health-port", str(port), "--health-address", "127.0.0.1")
    with started(argv(name, kit, *extra), ready_timeout=90) as running:
        assert health_address(running) == f"127.0.0.1:{port}"
        with grpc.insecure_channel(f"127.0.0.1:{port}") as plain:
            assert check(plain) == SERVING


def _library(line: str) -> bool:
    """A line the libraries print themselves: PyBullet on import, gRPC core's own log of a
    failed bind (E1215 08:23:33.196309 3006 add_port.cc:83] ...)."""
    return line.startswith("pybullet build time") or bool(re.match(r"[EWI]\d{4} ", line))


def refusal(command: list[str]) -> str:
    """The error line of a start that must fail with exit 2 before serving anything (after
    argparse's usage line, for a value argparse refuses)."""
    done = subprocess.run(command, capture_output=True, text=True, timeout=90, cwd=REPO)
    assert done.returncode == 2, (command, done.stdout, done.stderr)
    assert "listening on" not in done.stdout, done.stdout
    lines = [line for line in done.stderr.splitlines() if line.strip() and not _library(line)]
    assert lines and "Traceback" not in done.stderr, done.stderr
    assert all(line.startswith("usage:") or line.startswith(" ") for line in lines[:-1]), lines
    return lines[-1]


@pytest.mark.parametrize("name", ["skills", "executive", "world"])
def test_bad_health_flags_are_one_clear_line(name: str, kit: Kit, tmp_path: Path) -> None:
    port = free_port()

    def at(port_flag: str, *extra: str) -> list[str]:
        command = argv(name, kit, *extra)
        return [port_flag if a == "127.0.0.1:0" else a for a in command]

    same = refusal(at(f"127.0.0.1:{port}", "--health-port", str(port)))
    assert f"--health-port {port}" in same and "main port" in same, same
    assert "--health-port" in refusal(argv(name, kit, "--health-port", "70000"))
    assert "--health-port" in refusal(argv(name, kit, "--health-port", "eighty"))
    needs = refusal(argv(name, kit, "--health-address", "127.0.0.1"))
    assert "--health-address needs --health-port" in needs, needs
    with_port = refusal(argv(name, kit, "--health-port", "0", "--health-address", "h:1"))
    assert "--health-address 'h:1'" in with_port, with_port


def test_a_health_port_in_use_is_refused_with_its_address(kit: Kit) -> None:
    with started(argv("skills", kit, "--health-port", "0")) as first:
        taken = health_address(first).rsplit(":", 1)[1]
        for name in ("skills", "executive", "world"):
            line = refusal(argv(name, kit, "--health-port", taken))
            assert f"--health-port: cannot listen on 127.0.0.1:{taken}" in line, (name, line)

"""Skill servers that never answer, die and come back, against a real executive process.

No timing is asserted: a legitimate registration must complete while registrations to
black holes are still pending, and a state change is waited for (ListSkills polled until a
deadline), never slept for.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager

import grpc
import pytest
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2 as ex
from btexec.v1 import executive_pb2_grpc, skill_pb2, skill_pb2_grpc
from google.longrunning import operations_pb2

from tests.integration.trees import Counter, echo, task, tree
from tests.skills.conftest import black_holes, extra_skills_argv
from tests.support.loop_lag import LOOP_LAG_LIMIT, loop_figures_sync, loop_lag_max_sync
from tests.support.processes import (
    BTEXEC,
    PYTHON,
    REPO,
    ServerProcess,
    executive_argv,
    skill_server_argv,
    start_server,
    started,
)

R = bt.FailureReason
SERVING = skill_pb2.SKILL_SERVER_STATE_SERVING
UNAVAILABLE = skill_pb2.SKILL_SERVER_STATE_UNAVAILABLE
CHANGED_SKILLS = str(REPO / "tests" / "skills" / "changed_skills.py")


@contextmanager
def executive(*skill_servers: str) -> Iterator[tuple[ServerProcess, grpc.Channel]]:
    with (
        started(executive_argv(*skill_servers, extra=["--no-world"])) as process,
        grpc.insecure_channel(process.address) as channel,
    ):
        yield process, channel


def register_request(address: str, timeout_seconds: float) -> skill_pb2.RegisterSkillServerRequest:
    request = skill_pb2.RegisterSkillServerRequest(address=address)
    request.timeout.FromMilliseconds(int(timeout_seconds * 1000))
    return request


def server_state(channel: grpc.Channel, address: str) -> skill_pb2.SkillServer:
    response = skill_pb2_grpc.SkillRegistryStub(channel).ListSkills(
        skill_pb2.ListSkillsRequest(), timeout=10
    )
    found = [server for server in response.servers if server.address == address]
    assert len(found) == 1, f"{address} not listed once in {response.servers}"
    return found[0]


def wait_for_state(
    channel: grpc.Channel, address: str, state: int, within: float = 30.0
) -> skill_pb2.SkillServer:
    """Polls ListSkills until `address` is in `state` (the event), failing after `within`."""
    deadline = time.monotonic() + within
    while True:
        server = server_state(channel, address)
        if server.state == state:
            return server
        if time.monotonic() > deadline:
            pytest.fail(f"{address} not in state {state}: {server}")
        time.sleep(0.01)


def create_echo(channel: grpc.Channel) -> str:
    """Creates an operation of one Task calling echo (with a 600 s Task timeout)."""
    ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
    root = task(Counter(), "echo", echo("hi"), timeout=600)
    op = ops.CreateOperation(ex.CreateOperationRequest(behavior_tree=tree(root)), timeout=10)
    name: str = op.name
    return name


def start_and_wait(channel: grpc.Channel, name: str) -> operations_pb2.Operation:
    """Starts an operation and returns it done. WaitOperation's 20 s deadline is far below
    the Task's timeout: a Task that waited for it instead of failing at once fails this."""
    ops = executive_pb2_grpc.ExecutiveServiceStub(channel)
    ops.StartOperation(ex.StartOperationRequest(name=name), timeout=10)
    done: operations_pb2.Operation = ops.WaitOperation(
        ex.WaitOperationRequest(name=name), timeout=20
    )
    assert done.done
    return done


def run_echo(channel: grpc.Channel) -> operations_pb2.Operation:
    return start_and_wait(channel, create_echo(channel))


def failure_of(done: operations_pb2.Operation) -> ex.NodeFailure:
    failure = ex.NodeFailure()
    assert done.error.details and done.error.details[0].Unpack(failure), done
    return failure


def failure_of_or_none(done: operations_pb2.Operation) -> ex.NodeFailure | None:
    return failure_of(done) if done.HasField("error") else None


def btexec_skills(address: str, *args: str) -> str:
    result = subprocess.run(
        [BTEXEC, "skills", "--address", address, *args],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    return result.stdout


def restarted(port: int, argv: list[str]) -> ServerProcess:
    """The same kind of server, a new process, on the port the old one had."""
    return start_server([*argv[:-1], f"127.0.0.1:{port}"])


def test_a_registration_completes_while_four_to_black_holes_are_pending(
    basic_server: ServerProcess,
) -> None:
    with executive() as (_, channel), black_holes(4) as holes:
        stub = skill_pb2_grpc.SkillRegistryStub(channel)
        pending = [
            stub.RegisterSkillServer.future(register_request(hole.address, 30), timeout=60)
            for hole in holes
        ]
        for hole in holes:  # every one is being dialed at once: none waits for another
            assert hole.dialed.wait(20), f"{hole.address} never dialed"
        response = stub.RegisterSkillServer(register_request(basic_server.address, 30), timeout=60)
        assert [call.done() for call in pending] == [False] * 4
        assert response.server.address == basic_server.address
        assert response.server.state == SERVING
        assert {skill.id for skill in response.skills} >= {"echo", "noop"}
        for call in pending:
            call.cancel()


def test_a_registration_that_never_gets_an_answer_ends_at_its_deadline() -> None:
    with executive() as (_, channel), black_holes(1) as (hole,):
        stub = skill_pb2_grpc.SkillRegistryStub(channel)
        with pytest.raises(grpc.RpcError) as raised:
            stub.RegisterSkillServer(register_request(hole.address, 0.3), timeout=30)
        assert raised.value.code() == grpc.StatusCode.UNAVAILABLE
        assert raised.value.details() == (
            f"skill server {hole.address} did not describe its skills within 0.3 s"
        )
        listed = stub.ListSkills(skill_pb2.ListSkillsRequest(), timeout=10)
        assert list(listed.servers) == []


def test_past_sixteen_pending_registrations_is_resource_exhausted() -> None:
    with executive() as (process, channel), black_holes(17) as holes:
        stub = skill_pb2_grpc.SkillRegistryStub(channel)
        loop_lag_max_sync(process.address, reset=True)
        pending = [
            stub.RegisterSkillServer.future(register_request(hole.address, 30), timeout=60)
            for hole in holes[:16]
        ]
        for hole in holes[:16]:
            assert hole.dialed.wait(20), f"{hole.address} never dialed"
        with pytest.raises(grpc.RpcError) as raised:
            stub.RegisterSkillServer(register_request(holes[16].address, 30), timeout=30)
        assert raised.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
        assert "16 skill server registrations are already pending" in str(raised.value.details())
        assert not holes[16].dialed.is_set()
        for call in pending:
            call.cancel()
        loop = loop_figures_sync(process.address)
        print(loop)
        assert loop.hold <= LOOP_LAG_LIMIT, loop


@pytest.mark.parametrize(
    ("seconds", "nanos", "message"),
    [
        (0, 0, "must be positive, got 0 s"),
        (-1, 0, "-1 s is negative; a timeout must be positive"),
        (61, 0, "61 s exceeds the longest timeout, 60 s"),
        (1, -5, "seconds 1 and nanos -5 have different signs (they must agree)"),
        (0, 1_000_000_000, "nanos 1000000000 is outside -999,999,999 to 999,999,999"),
    ],
)
def test_a_registration_timeout_out_of_range_is_invalid(
    seconds: int, nanos: int, message: str
) -> None:
    with executive() as (_, channel):
        stub = skill_pb2_grpc.SkillRegistryStub(channel)
        request = skill_pb2.RegisterSkillServerRequest(address="127.0.0.1:1")
        request.timeout.seconds, request.timeout.nanos = seconds, nanos
        with pytest.raises(grpc.RpcError) as raised:
            stub.RegisterSkillServer(request, timeout=10)
        assert raised.value.code() == grpc.StatusCode.INVALID_ARGUMENT
        assert raised.value.details() == f"timeout: {message}"


def test_a_killed_server_turns_unavailable_fails_tasks_at_once_and_serves_again() -> None:
    with ExitStack() as stack:
        first = start_server(skill_server_argv())
        stack.callback(first.stop)
        address, port = first.address, first.port
        exec_process, channel = stack.enter_context(executive(address))
        serving = wait_for_state(channel, address, SERVING)
        assert failure_of_or_none(run_echo(channel)) is None

        before_kill_ns = time.time_ns()
        first.process.kill()
        first.process.wait(10)
        down = wait_for_state(channel, address, UNAVAILABLE)
        assert down.since.ToNanoseconds() >= before_kill_ns > serving.since.ToNanoseconds()
        assert down.last_error.startswith("UNAVAILABLE: ")
        assert "echo" in down.skill_ids  # still known
        listed = skill_pb2_grpc.SkillRegistryStub(channel).ListSkills(
            skill_pb2.ListSkillsRequest(), timeout=10
        )
        assert {s.server_state for s in listed.skills if s.server_address == address} == {
            UNAVAILABLE
        }

        text = btexec_skills(exec_process.address)
        assert f"echo  ({address}, UNAVAILABLE)" in text
        assert f"skill servers:\n  {address}  UNAVAILABLE since " in text
        assert down.last_error in text
        assert f"{address}  UNAVAILABLE since " in btexec_skills(exec_process.address, "--servers")

        failure = failure_of(run_echo(channel))
        assert failure.failure_reason == R.FAILURE_REASON_SKILL_UNAVAILABLE
        assert failure.failure_message.startswith(
            f"skill server {address} for 'echo' is unavailable since "
        )

        second = restarted(port, skill_server_argv())
        stack.callback(second.stop)
        back = wait_for_state(channel, address, SERVING)
        assert back.since.ToNanoseconds() > down.since.ToNanoseconds()
        assert back.last_error == down.last_error  # why it was last down, kept
        assert back.skill_set_change == ""
        assert failure_of_or_none(run_echo(channel)) is None
        assert f"echo  ({address}, SERVING)" in btexec_skills(exec_process.address)


def test_a_server_back_with_other_skills_says_how_they_changed() -> None:
    with ExitStack() as stack:
        first = start_server(skill_server_argv())
        stack.callback(first.stop)
        address, port = first.address, first.port
        _, channel = stack.enter_context(executive(address))
        first.stop()
        wait_for_state(channel, address, UNAVAILABLE)
        created = create_echo(channel)  # its skills are still known
        second = restarted(port, extra_skills_argv())
        stack.callback(second.stop)
        back = wait_for_state(channel, address, SERVING)
        assert back.skill_set_change.startswith("no longer offers 'dio_read_input', 'echo', ")
        assert "; now also offers 'crash', 'returns_none', " in back.skill_set_change
        assert "sync_wait" in back.skill_ids and "echo" not in back.skill_ids
        failure = failure_of(start_and_wait(channel, created))
        assert failure.failure_reason == R.FAILURE_REASON_SKILL_UNAVAILABLE
        assert failure.failure_message == (
            f"skill server {address} no longer offers 'echo' (it came back with other skills)"
        )


def test_a_server_back_with_skills_that_cannot_be_loaded_stays_unavailable() -> None:
    with ExitStack() as stack:
        first = start_server(skill_server_argv())
        stack.callback(first.stop)
        address, port = first.address, first.port
        _, channel = stack.enter_context(executive(address))
        first.stop()
        down = wait_for_state(channel, address, UNAVAILABLE)
        second = restarted(port, [PYTHON, CHANGED_SKILLS, "--listen", "127.0.0.1:0"])
        stack.callback(second.stop)
        deadline = time.monotonic() + 30
        while server_state(channel, address).last_error == down.last_error:
            assert time.monotonic() < deadline, "the changed server was never described"
            time.sleep(0.01)
        refused = server_state(channel, address)
        assert refused.state == UNAVAILABLE
        assert refused.since == down.since
        assert refused.last_error.startswith("it came back with skills the executive cannot load")
        assert "'btexec/examples/v1/basic.proto' that differs" in refused.last_error
        failure = failure_of(run_echo(channel))
        assert failure.failure_reason == R.FAILURE_REASON_SKILL_UNAVAILABLE
        assert "cannot load" in failure.failure_message


def test_skill_register_timeout_is_the_default_deadline_of_a_registration() -> None:
    """With --skill-register-timeout 0.4, a registration that names no timeout gives up while
    one that asks for 20 s is still pending (no clock is read: one ends before the other)."""
    argv = executive_argv(extra=["--no-world", "--skill-register-timeout", "0.4"])
    with (
        started(argv) as process,
        grpc.insecure_channel(process.address) as channel,
        black_holes(2) as (short, long),
    ):
        stub = skill_pb2_grpc.SkillRegistryStub(channel)
        patient = stub.RegisterSkillServer.future(register_request(long.address, 20), timeout=30)
        quick = stub.RegisterSkillServer.future(
            skill_pb2.RegisterSkillServerRequest(address=short.address), timeout=30
        )
        with pytest.raises(grpc.RpcError) as raised:
            quick.result()
        assert raised.value.code() == grpc.StatusCode.UNAVAILABLE
        assert not patient.done()
        patient.cancel()


def test_skill_register_timeout_out_of_range_is_refused_at_start() -> None:
    for value in ("0", "61", "soon"):
        result = subprocess.run(
            [BTEXEC, "serve", "--skill-register-timeout", value],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert result.returncode == 2, result
        assert "--skill-register-timeout" in result.stderr

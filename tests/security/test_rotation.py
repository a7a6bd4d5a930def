"""Tokens rotate on SIGHUP without a restart, and no token ever reaches the server's output."""

from __future__ import annotations

import secrets
import signal
import time
from pathlib import Path

import grpc
from btexec.client.credentials import Credentials
from btexec.server.security.tokens import token_digest
from btexec.v1 import executive_pb2, executive_pb2_grpc

from tests.support.processes import ServerProcess, executive_argv, started

DEADLINE = 20.0


def _code(address: str, token: str, create: bool = False) -> grpc.StatusCode:
    """The status of one call with `token` (plaintext on loopback: gRPC local credentials)."""
    with Credentials(token=token).channel(address) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        try:
            if create:
                stub.CreateOperation(executive_pb2.CreateOperationRequest(), timeout=5)
            else:
                stub.ListOperations(executive_pb2.ListOperationsRequest(), timeout=5)
        except grpc.RpcError as error:
            return error.code()
    return grpc.StatusCode.OK


def _wait_for_line(server: ServerProcess, text: str, after: int) -> None:
    deadline = time.monotonic() + DEADLINE
    while not any(text in line for line in server.output[after:]):
        assert time.monotonic() < deadline, f"no {text!r} in:\n{''.join(server.output)}"
        time.sleep(0.05)


def test_sighup_rotation_and_no_token_in_any_log(tmp_path: Path) -> None:
    old, new, viewer = (secrets.token_urlsafe(24) for _ in range(3))
    tokens = tmp_path / "tokens"
    tokens.write_text(f"operator alice {token_digest(old)}\nviewer victor {token_digest(viewer)}\n")
    env = {"BTEXEC_LOG": "DEBUG", "GRPC_VERBOSITY": "debug"}
    argv = executive_argv(extra=["--no-world", "--tokens", str(tokens)])
    with started(argv, env=env) as server:
        assert _code(server.address, old) == grpc.StatusCode.OK
        assert _code(server.address, new) == grpc.StatusCode.UNAUTHENTICATED
        assert _code(server.address, viewer, create=True) == grpc.StatusCode.PERMISSION_DENIED

        tokens.write_text(f"operator alice {token_digest(new)}\n")
        mark = len(server.output)
        server.process.send_signal(signal.SIGHUP)
        _wait_for_line(server, "tokens reloaded", mark)
        deadline = time.monotonic() + DEADLINE
        while _code(server.address, old) != grpc.StatusCode.UNAUTHENTICATED:
            assert time.monotonic() < deadline, "the old token still works after SIGHUP"
        assert _code(server.address, new) == grpc.StatusCode.OK
        assert _code(server.address, viewer) == grpc.StatusCode.UNAUTHENTICATED

        tokens.write_text("operator alice not-a-hash\n")  # a bad file keeps what is in force
        mark = len(server.output)
        server.process.send_signal(signal.SIGHUP)
        _wait_for_line(server, "kept the previous tokens", mark)
        assert _code(server.address, new) == grpc.StatusCode.OK
        assert server.process.poll() is None
    output = "".join(server.output)
    assert "refused" in output  # refusals are logged at DEBUG/INFO ...
    for token in (old, new, viewer):
        assert token not in output  # ... without any token

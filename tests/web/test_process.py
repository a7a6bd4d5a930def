"""`btexec web` as a process, without a browser: the ready line, port 0, a clean stop on
SIGTERM and SIGINT, one-line errors for bad flags, and the SSE stream's Last-Event-ID mapped
onto WatchOperation's after_sequence (a resume sends exactly the rest)."""

from __future__ import annotations

import json
import signal
import subprocess
import urllib.request
from collections.abc import Iterator

import grpc
import pytest
from btexec.v1 import executive_pb2, executive_pb2_grpc

from tests.support.processes import BTEXEC, ServerProcess, executive_argv, started
from tests.web import trees
from tests.web.browser import web_process

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def plain_executive(skills: ServerProcess) -> Iterator[ServerProcess]:
    with started(executive_argv(skills.address, extra=["--no-world"])) as server:
        yield server


def _post(url: str, body: dict[str, object]) -> dict[str, object]:
    data = json.dumps(body).encode()
    request = urllib.request.Request(url, data, {"content-type": "application/json"})
    with urllib.request.urlopen(request, timeout=30) as answer:
        result: dict[str, object] = json.load(answer)
        return result


def _sse_ids(url: str, headers: dict[str, str]) -> list[int]:
    """The ids of one stream, read until its `end` event."""
    ids: list[int] = []
    request = urllib.request.Request(url, headers=headers)
    with urllib.request.urlopen(request, timeout=60) as stream:
        for raw in stream:
            line = raw.decode().rstrip("\n")
            if line.startswith("id: "):
                ids.append(int(line[4:]))
            if line == "event: end":
                break
    return ids


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_ready_line_port_zero_and_a_clean_stop(plain_executive: ServerProcess, sig: int) -> None:
    with web_process(plain_executive.address) as web:
        assert web.output[-1].strip() == f"btexec web listening on {web.address}"
        assert web.address.startswith("http://127.0.0.1:") and web.port != 0
        with urllib.request.urlopen(f"{web.address}/", timeout=30) as page:
            assert b"Operations" in page.read()
        # A stream that never ends by itself stays open across the stop.
        with urllib.request.urlopen(f"{web.address}/api/operations-stream", timeout=30) as live:
            assert live.readline().startswith(b"retry:")
            web.process.send_signal(sig)
            assert web.process.wait(30) == 0
        assert "btexec web stopped" in "".join(web.output)


def test_bad_listen_address_is_one_line() -> None:
    result = subprocess.run(
        [BTEXEC, "web", "--listen", "nowhere"], capture_output=True, text=True, timeout=60
    )
    assert result.returncode == 2
    assert result.stderr.count("\n") == 1 and "HOST:PORT" in result.stderr


def test_last_event_id_resumes_exactly(plain_executive: ServerProcess) -> None:
    with (
        web_process(plain_executive.address) as web,
        grpc.insecure_channel(plain_executive.address) as channel,
    ):
        created = _post(f"{web.address}/api/operations", {"text": trees.naps(3, 0.01)})
        name = f"operations/{created['id']}"
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        stub.WaitOperation(executive_pb2.WaitOperationRequest(name=name), timeout=60)
        recorded = [
            e.sequence
            for e in stub.WatchOperation(executive_pb2.WatchOperationRequest(name=name), timeout=60)
        ]
        url = f"{web.address}/api/operations/{created['id']}/events"
        assert _sse_ids(url, {}) == recorded
        middle = recorded[len(recorded) // 2]
        assert _sse_ids(url, {"Last-Event-ID": str(middle)}) == [s for s in recorded if s > middle]
        with pytest.raises(urllib.error.HTTPError) as refused:
            _sse_ids(url, {"Last-Event-ID": "soon"})
        assert refused.value.code == 400

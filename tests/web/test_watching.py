"""The web view follows operations with WatchOperationBatches, and with WatchOperation from an
executive that refuses it (web/watching.py), behind the recording proxy of tests/watching: the
same SSE stream to the browser either way, byte for byte, resumption included; a refusal is
tried once per connection; a caller denied both streams does not turn batches off for the
other sessions; the operation page in chromium shows every event on both paths."""

from __future__ import annotations

import json
import urllib.request
from collections.abc import AsyncIterator, Iterator
from typing import Any

import grpc
import pytest
from btexec.v1 import executive_pb2, executive_pb2_grpc

from tests.support.processes import ServerProcess
from tests.watching.proxy import BATCHES, PER_EVENT, RecordingProxy, recording_proxy
from tests.web import trees
from tests.web.browser import PageErrors, web_process

pytestmark = pytest.mark.timeout(300)
# The session token the denying proxy refuses both watch methods to.
STRANGER = "stranger-token-xxxxxxxxxxxxxxxxxxxx"


@pytest.fixture(scope="module")
def stub(executive: ServerProcess) -> Iterator[executive_pb2_grpc.ExecutiveServiceStub]:
    with grpc.insecure_channel(executive.address) as channel:
        yield executive_pb2_grpc.ExecutiveServiceStub(channel)


class DenyingProxy(RecordingProxy):
    """The recording proxy as an executive whose role table lacks the batch stream: it
    denies WatchOperationBatches to everyone (PERMISSION_DENIED, as a token-checking
    executive does for a method it does not name), and WatchOperation too to STRANGER."""

    def service(
        self, details: grpc.HandlerCallDetails
    ) -> grpc.RpcMethodHandler[bytes, bytes] | None:
        handler = super().service(details)
        metadata = dict(details.invocation_metadata or ())
        stranger = metadata.get("authorization") == f"Bearer {STRANGER}"
        if details.method == BATCHES or (details.method == PER_EVENT and stranger):
            return grpc.stream_stream_rpc_method_handler(_deny)
        return handler


async def _deny(requests: AsyncIterator[bytes], context: Any) -> AsyncIterator[bytes]:
    await context.abort(grpc.StatusCode.PERMISSION_DENIED, "this role may not watch that way")
    yield b""  # never reached: abort raises


def run_to_the_end(web: ServerProcess, stub: Any, text: str) -> tuple[str, list[int]]:
    """Start `text` through the page's endpoint, wait for its end; (its id, its sequences as
    WatchOperation sends them straight from the executive)."""
    body = json.dumps({"text": text}).encode()
    request = urllib.request.Request(
        f"{web.address}/api/operations", body, {"content-type": "application/json"}
    )
    with urllib.request.urlopen(request, timeout=30) as answer:
        op = str(json.load(answer)["id"])
    name = f"operations/{op}"
    stub.WaitOperation(executive_pb2.WaitOperationRequest(name=name), timeout=120)
    events = stub.WatchOperation(executive_pb2.WatchOperationRequest(name=name), timeout=60)
    return op, [e.sequence for e in events]


def sse_text(url: str, headers: dict[str, str] | None = None) -> str:
    """One SSE stream as the browser receives it, up to and including its last message."""
    lines: list[str] = []
    request = urllib.request.Request(url, headers=headers or {})
    with urllib.request.urlopen(request, timeout=60) as b:
        for raw in b:
            lines.append(raw.decode())
            if lines[-1].startswith(("event: end", "event: failure")):
                lines.append(b.readline().decode())  # its data line
                break
    return "".join(lines)


def ids(text: str) -> list[int]:
    return [int(line[4:]) for line in text.splitlines() if line.startswith("id: ")]


def test_batches_or_a_fallback_send_the_browser_the_same_stream(
    executive: ServerProcess, stub: Any
) -> None:
    """Two web processes, one in front of the executive as it is, one in front of it without
    WatchOperationBatches: each SSE stream (whole, resumed, the profile, an unknown operation's
    one error) is the same text."""
    seen: dict[str, tuple[str, str, Any, str]] = {}
    op, recorded = "", []
    for label, refused in (("batches", frozenset()), ("fallback", frozenset({BATCHES}))):
        with (
            recording_proxy(executive.address, refused) as proxy,
            web_process(proxy.address) as web,
        ):
            if not op:
                op, recorded = run_to_the_end(web, stub, trees.naps(4, 0.01))
            url = f"{web.address}/api/operations/{op}/events"
            whole = sse_text(url)
            middle = recorded[len(recorded) // 2]
            rest = sse_text(url, {"Last-Event-ID": str(middle)})
            with urllib.request.urlopen(f"{url.removesuffix('/events')}/profile", timeout=60) as p:
                profile = json.load(p)
            assert ids(whole) == recorded, label
            assert ids(rest) == [s for s in recorded if s > middle], label
            assert whole.startswith("retry: ") and "event: end\n" in whole, label
            assert profile["runs"] >= 1 and len(profile["durations"]) == 5, label  # 1 + 4 naps
            if refused:  # tried once on the connection, then WatchOperation every time
                assert proxy.watches() == ["WatchOperationBatches"] + ["WatchOperation"] * 3
            else:
                assert proxy.watches() == ["WatchOperationBatches"] * 3
            unknown = sse_text(f"{web.address}/api/operations/no-such-op/events")
            assert "event: failure" in unknown and '"code":"NOT_FOUND"' in unknown, label
            assert "no-such-op" in unknown, label
            seen[label] = (whole, rest, profile, unknown)
    assert seen["batches"] == seen["fallback"]


def test_a_caller_denied_both_streams_leaves_batches_to_the_others(
    executive: ServerProcess, stub: Any
) -> None:
    """PERMISSION_DENIED on the batch stream falls back; it is remembered on the connection
    only once WatchOperation answered the same caller (the gateway carries every session)."""
    proxy = DenyingProxy(executive.address)
    proxy.start()
    try:
        with web_process(proxy.address) as web:
            op, recorded = run_to_the_end(web, stub, trees.naps(2, 0.01))
            url = f"{web.address}/api/operations/{op}/events"
            cookie = {"Cookie": f"btexec_session={STRANGER}"}
            denied = sse_text(url, cookie)
            assert ids(denied) == []
            assert "event: failure" in denied and '"code":"PERMISSION_DENIED"' in denied
            assert proxy.watches() == ["WatchOperationBatches", "WatchOperation"]
            assert ids(sse_text(url)) == recorded  # still tries batches, then falls back
            assert proxy.watches()[2:] == ["WatchOperationBatches", "WatchOperation"]
            assert ids(sse_text(url)) == recorded  # now straight to WatchOperation
            assert proxy.watches()[4:] == ["WatchOperation"]
    finally:
        proxy.close()


@pytest.mark.parametrize("refused", [frozenset(), frozenset({BATCHES})], ids=["batches", "older"])
def test_the_operation_page_shows_every_event_on_either_stream(
    browser: Any, executive: ServerProcess, stub: Any, refused: frozenset[str]
) -> None:
    """Open from before the start, the page counts each event once, in sequence order."""
    with (
        recording_proxy(executive.address, refused) as proxy,
        web_process(proxy.address) as web,
    ):
        body = json.dumps({"text": trees.naps(6, 0.05), "start": False}).encode()
        request = urllib.request.Request(
            f"{web.address}/api/operations", body, {"content-type": "application/json"}
        )
        with urllib.request.urlopen(request, timeout=30) as answer:
            op = str(json.load(answer)["id"])
        page = browser.new_page()
        errors = PageErrors(page)
        page.goto(f"{web.address}/operations/{op}")
        page.wait_for_selector("main[data-ready=true]", timeout=60_000)
        name = f"operations/{op}"
        stub.StartOperation(executive_pb2.StartOperationRequest(name=name), timeout=30)
        page.wait_for_selector("main[data-operation-state=SUCCEEDED]", timeout=120_000)
        page.wait_for_selector("#stream-status:has-text('run ended')", timeout=30_000)
        recorded = [
            e.sequence
            for e in stub.WatchOperation(executive_pb2.WatchOperationRequest(name=name), timeout=60)
        ]
        assert page.evaluate("window.__btexec.sequences") == recorded
        assert page.evaluate("window.__btexec.duplicates") == 0
        watches = proxy.watches()
        if refused:
            assert watches[0] == "WatchOperationBatches" and len(watches) >= 2
            assert set(watches[1:]) == {"WatchOperation"}
        else:
            assert watches and set(watches) == {"WatchOperationBatches"}
        assert errors.messages == []
        page.close()

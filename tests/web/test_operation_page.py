"""The operation page in real headless chromium against real processes: live node states in
the order the record holds them, final states equal to GetOperation's, the cancel button,
a reconnect across a killed web process, replay, a 2,000-node tree, the world camera."""

from __future__ import annotations

import json
import statistics
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import pytest
from btexec.client.cli import _model
from btexec.v1 import behavior_tree_pb2, executive_pb2, executive_pb2_grpc
from google.longrunning import operations_pb2

from tests.support.processes import REPO, ServerProcess
from tests.web import trees
from tests.web.browser import PageErrors, report, web_process

pytestmark = pytest.mark.timeout(300)
Key = tuple[str, int]

# Records, per node, every data-state the DOM showed (each mutation's old value, then now).
OBSERVE = """() => {
  const seen = (window.__shown = {});
  const key = (g) => `${g.dataset.treeId}/${g.dataset.nodeId}`;
  for (const g of document.querySelectorAll('g.node')) seen[key(g)] = [];
  new MutationObserver((records) => {
    for (const r of records) {
      if (r.attributeName === 'data-state') seen[key(r.target)].push(r.oldValue);
    }
  }).observe(document.getElementById('graph'),
    {subtree: true, attributes: true, attributeOldValue: true, attributeFilter: ['data-state']});
}"""
SHOWN = """() => {
  const out = {};
  for (const g of document.querySelectorAll('g.node')) {
    const key = `${g.dataset.treeId}/${g.dataset.nodeId}`;
    out[key] = [...window.__shown[key], g.dataset.state];
  }
  return out;
}"""
DOM_STATES = """() => Object.fromEntries([...document.querySelectorAll('g.node')].map(
  (g) => [`${g.dataset.treeId}/${g.dataset.nodeId}`, g.dataset.state]))"""


@pytest.fixture(scope="module")
def stub(executive: ServerProcess) -> Iterator[executive_pb2_grpc.ExecutiveServiceStub]:
    with grpc.insecure_channel(executive.address) as channel:
        yield executive_pb2_grpc.ExecutiveServiceStub(channel)


def base(web: ServerProcess) -> str:
    return web.address


def create(web: ServerProcess, text: str) -> str:
    """An ACCEPTED operation made through the page's own endpoint; returns its id."""
    body = json.dumps({"text": text, "format": "json", "start": False}).encode()
    request = urllib.request.Request(
        f"{base(web)}/api/operations", body, {"content-type": "application/json"}
    )
    with urllib.request.urlopen(request, timeout=30) as answer:
        return str(json.load(answer)["id"])


def events_of(stub: executive_pb2_grpc.ExecutiveServiceStub, op: str) -> list[Any]:
    request = executive_pb2.WatchOperationRequest(name=f"operations/{op}")
    return list(stub.WatchOperation(request, timeout=120))


def shown_from_record(events: list[Any], keys: list[str]) -> dict[str, list[str]]:
    """What a page open from before the start must show: each node's old state, then each new."""
    shown: dict[str, list[str]] = {k: [] for k in keys}
    for event in events:
        if event.operation_state or _is_write(event):
            continue
        key = f"{event.tree_id}/{event.node_id}"
        if not shown[key]:
            shown[key].append(_state(event.old_state))
        shown[key].append(_state(event.new_state))
    return {k: v or ["ACCEPTED"] for k, v in shown.items()}


def _is_write(event: Any) -> bool:
    """A blackboard write (NodeStateEvent.blackboard), not a state change."""
    return bool(event.HasField("blackboard"))


def _state(value: int) -> str:
    from btexec.v1 import behavior_tree_pb2

    return str(behavior_tree_pb2.NodeState.Name(value)).removeprefix("NODE_STATE_")


def final_states(operation: operations_pb2.Operation) -> dict[str, str]:
    metadata = executive_pb2.RunMetadata()
    operation.metadata.Unpack(metadata)
    root = _model.build(metadata.behavior_tree)
    return {f"{v.tree_id}/{v.node.id}": _state(v.node.state) for v in _model.walk(root)}


def open_operation(browser: Any, web: ServerProcess, op: str) -> tuple[Any, PageErrors]:
    page = browser.new_page()
    errors = PageErrors(page)
    page.goto(f"{base(web)}/operations/{op}")
    page.wait_for_selector("main[data-ready=true]", timeout=60_000)
    page.evaluate(OBSERVE)
    return page, errors


def wait_operation_state(page: Any, state: str, timeout: float = 120_000) -> None:
    page.wait_for_selector(f"main[data-operation-state={state}]", timeout=timeout)


def start(stub: executive_pb2_grpc.ExecutiveServiceStub, op: str) -> None:
    stub.StartOperation(executive_pb2.StartOperationRequest(name=f"operations/{op}"), timeout=30)


def print_latency(page: Any, label: str) -> float:
    latencies = page.evaluate("window.__btexec.latencies")
    median = statistics.median(latencies) if latencies else float("nan")
    report(
        f"{label}: commit-to-DOM latency median {median:.1f} ms over {len(latencies)} events "
        f"(target <= 100 ms)"
    )
    return median


def camera_fingerprint(page: Any) -> str:
    return str(
        page.evaluate("""async () => { const img = document.getElementById('camera');
      while (!img.complete || !img.naturalWidth) await img.decode().catch(() => null);
      const c = document.createElement('canvas');
      c.width = img.naturalWidth; c.height = img.naturalHeight;
      c.getContext('2d').drawImage(img, 0, 0); return c.toDataURL(); }""")
    )


def test_pick_and_place_live(browser: Any, cell: ServerProcess, tmp_path: Path) -> None:
    """A real pick-and-place: each node's states in order, final states equal GetOperation's,
    the camera image changes, no console errors."""
    with (
        web_process(cell.address) as web,
        grpc.insecure_channel(cell.address) as channel,
    ):
        _pick_and_place(
            browser, web, cell, executive_pb2_grpc.ExecutiveServiceStub(channel), tmp_path
        )


def _pick_and_place(
    browser: Any, web: ServerProcess, executive: ServerProcess, stub: Any, tmp_path: Path
) -> None:
    sys.path.insert(0, str(REPO / "examples"))
    import pick_and_place  # type: ignore[import-not-found]
    from btexec.client import connect

    solution = connect(executive.address)
    cell = pick_and_place.Cell.read(executive.address)
    from btexec.client.tree import as_tree

    tree = as_tree(pick_and_place.build_tree(solution.skills, cell, tmp_path)).proto()
    created = stub.CreateOperation(executive_pb2.CreateOperationRequest(behavior_tree=tree))
    op = created.name.removeprefix("operations/")
    page, errors = open_operation(browser, web, op)
    page.wait_for_function("window.__btexec.frames >= 1", timeout=60_000)
    before = camera_fingerprint(page)
    frames_before = page.evaluate("window.__btexec.frames")
    started_at = time.monotonic()
    start(stub, op)
    wait_operation_state(page, "SUCCEEDED", timeout=240_000)
    elapsed = time.monotonic() - started_at
    page.wait_for_function(f"window.__btexec.frames >= {frames_before + 2}", timeout=30_000)
    frames = page.evaluate("window.__btexec.frames") - frames_before
    after = camera_fingerprint(page)
    events = events_of(stub, op)
    keys = list(page.evaluate(DOM_STATES))
    assert page.evaluate(SHOWN) == shown_from_record(events, keys)
    operation = stub.GetOperation(executive_pb2.GetOperationRequest(name=f"operations/{op}"))
    assert page.evaluate(DOM_STATES) == final_states(operation)
    assert before != after, "the camera image did not change during the pick-and-place"
    print_latency(page, "pick-and-place")
    report(
        f"world camera: {frames} frames in {elapsed:.1f} s ({frames / elapsed:.1f}/s, "
        f"target >= 5/s while visible)"
    )
    assert errors.messages == []
    page.close()


def test_cancel_button_cancels_a_running_sleep(browser: Any, web: ServerProcess, stub: Any) -> None:
    op = create(web, trees.long_nap(120))
    page, errors = open_operation(browser, web, op)
    assert page.is_disabled("#btn-cancel")
    start(stub, op)
    page.wait_for_selector("g.node[data-node-id='1'][data-state=RUNNING]", timeout=60_000)
    assert page.is_enabled("#btn-cancel") and page.is_disabled("#btn-rerun")
    page.click("#btn-cancel")
    wait_operation_state(page, "CANCELED", timeout=60_000)
    operation = stub.GetOperation(executive_pb2.GetOperationRequest(name=f"operations/{op}"))
    metadata = executive_pb2.RunMetadata()
    operation.metadata.Unpack(metadata)
    assert metadata.state == executive_pb2.OPERATION_STATE_CANCELED
    page.wait_for_selector("g.node[data-node-id='1'][data-state=CANCELED]", timeout=30_000)
    assert page.is_enabled("#btn-rerun") and page.is_disabled("#btn-cancel")
    assert errors.messages == []
    page.close()


def test_reconnect_after_the_web_process_is_killed(
    browser: Any, executive: ServerProcess, stub: Any
) -> None:
    """The browser's Last-Event-ID becomes after_sequence: nothing missing, nothing twice."""
    with web_process(executive.address) as first:
        port = first.port
        op = create(first, trees.naps(12, 0.25))
        page, errors = open_operation(browser, first, op)
        start(stub, op)
        page.wait_for_function("window.__btexec.events >= 8", timeout=60_000)
        first.process.kill()
        first.process.wait(10)
        seen_at_kill = page.evaluate("window.__btexec.events")
        # Let the run go on without the web process: wait for 6 more events in the record.
        request = executive_pb2.WatchOperationRequest(
            name=f"operations/{op}", after_sequence=seen_at_kill
        )
        stream = stub.WatchOperation(request, timeout=60)
        for _, _event in zip(range(6), stream, strict=False):
            pass
        stream.cancel()
    with web_process(executive.address, listen=f"127.0.0.1:{port}"):
        wait_operation_state(page, "SUCCEEDED", timeout=120_000)
        page.wait_for_selector("#stream-status:has-text('run ended')", timeout=30_000)
        events = events_of(stub, op)
        keys = list(page.evaluate(DOM_STATES))
        assert page.evaluate("window.__btexec.events") == len(events)
        assert page.evaluate("window.__btexec.duplicates") == 0
        assert page.evaluate(SHOWN) == shown_from_record(events, keys)
        assert page.evaluate("window.__btexec.sequences") == [e.sequence for e in events]
        # The page saw the connection drop (a reload would not count as a resume).
        assert seen_at_kill < len(events)
        # Only what the browser logs while the web process is down.
        down = (
            "ERR_CONNECTION_REFUSED",
            "ERR_EMPTY_RESPONSE",
            "ERR_CONNECTION_RESET",
            "ERR_INCOMPLETE_CHUNKED_ENCODING",
            # a world snapshot (PNG) cut off by the kill mid-body
            "ERR_CONTENT_LENGTH_MISMATCH",
        )
        assert [m for m in errors.messages if not any(d in m for d in down)] == []
        page.close()


# Holds the page's animation frames (the DOM pass that draws events) until RELEASE_FRAMES.
HOLD_FRAMES = """() => { window.__held = []; window.__raf = window.requestAnimationFrame;
  window.requestAnimationFrame = (f) => window.__held.push(f); }"""
RELEASE_FRAMES = """() => { window.requestAnimationFrame = window.__raf;
  for (const f of window.__held.splice(0)) f(performance.now()); }"""


def test_a_relayout_between_an_event_and_its_frame_keeps_every_state(
    browser: Any, web: ServerProcess, stub: Any
) -> None:
    """A redraw of the whole graph (here: the breakpoint list answering late, as on a loaded
    machine) that lands after an event arrived but before its animation frame drew it still
    shows that node's every state in turn. It used to draw the row at its newest state at
    once: test_reconnect_after_the_web_process_is_killed's flake, root/1's ACCEPTED -> RUNNING
    never shown."""
    op = create(web, trees.naps(2, 0.05))
    page = browser.new_page()
    errors = PageErrors(page)
    held: list[Any] = []  # the page's breakpoint request, answered once events are pending
    page.route(f"**/api/operations/{op}/breakpoints", lambda route: held.append(route))
    page.goto(f"{base(web)}/operations/{op}")
    page.wait_for_selector("main[data-ready=true]", timeout=60_000)
    page.evaluate(OBSERVE)
    tree_id = page.get_attribute("g.node[data-node-id='3']", "data-tree-id")
    point = behavior_tree_pb2.Breakpoint(
        tree_id=tree_id, node_id=3, type=behavior_tree_pb2.BREAKPOINT_TYPE_BEFORE
    )
    name = f"operations/{op}"
    stub.CreateBreakpoint(executive_pb2.CreateBreakpointRequest(name=name, breakpoint=point))
    page.evaluate(HOLD_FRAMES)
    start(stub, op)
    # The operation's RUNNING, the root's and nap 1's: received, none drawn yet.
    page.wait_for_function("window.__btexec.events >= 3", timeout=60_000)
    assert page.get_attribute("g.node[data-node-id='1']", "data-state") == "ACCEPTED"
    assert len(held) == 1
    held[0].continue_()
    page.wait_for_selector("g.node[data-node-id='3'] circle.bp-before", timeout=30_000)
    page.evaluate(RELEASE_FRAMES)
    wait_operation_state(page, "SUSPENDED", timeout=60_000)
    stub.ResumeOperation(
        executive_pb2.ResumeOperationRequest(name=name, mode=executive_pb2.RESUME_MODE_CONTINUE)
    )
    wait_operation_state(page, "SUCCEEDED", timeout=60_000)
    page.wait_for_selector("#stream-status:has-text('run ended')", timeout=30_000)
    events = events_of(stub, op)
    keys = list(page.evaluate(DOM_STATES))
    assert page.evaluate(SHOWN) == shown_from_record(events, keys)
    assert errors.messages == []
    page.close()


def test_replay_slider_shows_the_record_at_event_n(
    browser: Any, web: ServerProcess, stub: Any
) -> None:
    op = create(web, trees.naps(4, 0.05))
    page, errors = open_operation(browser, web, op)
    start(stub, op)
    wait_operation_state(page, "SUCCEEDED")
    page.wait_for_selector("#stream-status:has-text('run ended')", timeout=30_000)
    events = events_of(stub, op)
    operation = stub.GetOperation(executive_pb2.GetOperationRequest(name=f"operations/{op}"))
    finals = final_states(operation)
    for count in (0, 1, 3, len(events) // 2, len(events) - 1):
        page.evaluate(
            "(n) => { const s = document.getElementById('replay'); s.value = n;"
            " s.dispatchEvent(new Event('input')); }",
            count,
        )
        expected = {k: "ACCEPTED" for k in finals}
        for event in events[:count]:
            if not event.operation_state and not _is_write(event):
                expected[f"{event.tree_id}/{event.node_id}"] = _state(event.new_state)
        assert page.evaluate(DOM_STATES) == expected, f"at event {count}"
        if count:
            assert page.get_attribute("main", "data-replay-sequence") == str(
                events[count - 1].sequence
            )
        board: dict[str, Any] = {}
        for event in events[:count]:
            if _is_write(event):
                write = event.blackboard
                board[write.key] = None if write.deleted else write.value.type_url
        shown = page.eval_on_selector_all(
            "#bb-body tr[data-key]",
            "rows => rows.map(r => [r.dataset.key, r.children[1].textContent])",
        )
        assert dict(shown) == {
            k: t.rsplit("/", 1)[-1] for k, t in board.items() if t is not None
        }, f"blackboard at event {count}"
    page.click("#live")
    assert page.evaluate(DOM_STATES) == finals
    assert errors.messages == []
    page.close()


def test_a_2000_node_tree_renders_and_stays_responsive(
    browser: Any, web: ServerProcess, stub: Any
) -> None:
    """Render time of 2,000 nodes, then the longest frame gap and a click's answer time while
    the tree runs and its events stream (figures printed; no wall-clock assertion)."""
    op = create(web, trees.wide(2000))
    page = browser.new_page()
    errors = PageErrors(page)
    started_at = time.monotonic()
    page.goto(f"{base(web)}/operations/{op}")
    page.wait_for_selector("main[data-ready=true]", timeout=60_000)
    load = time.monotonic() - started_at
    assert page.locator("g.node").count() == 2000
    render = page.evaluate("window.__btexec.renderMs")
    report(
        f"2,000-node tree: page ready in {load * 1000:.0f} ms, graph rendered in "
        f"{render:.0f} ms (target <= 2000 ms)"
    )
    page.evaluate(FRAME_GAPS)
    start(stub, op)
    page.wait_for_function("window.__btexec.events >= 200", timeout=60_000)
    clicked = time.monotonic()
    page.click("g.node[data-node-id='1500']")
    page.wait_for_selector("#details h2:has-text('echo 1499')", timeout=30_000)
    answer = time.monotonic() - clicked
    # In the page: a click queued behind the streaming events, to the next frame after its
    # details are drawn (Playwright's click above also waits for the row to be stable).
    in_page = [page.evaluate(CLICK_IN_PAGE, node) for node in (700, 1200, 1900)]
    wait_operation_state(page, "SUCCEEDED", timeout=240_000)
    events = page.evaluate("window.__btexec.events")
    gaps = page.evaluate("window.__gaps")
    script = page.evaluate("window.__btexec.scriptMs")
    flushes = page.evaluate("window.__btexec.flushes")
    # The DOM follows the model in batches (one pass per animation frame), never once per event.
    assert 0 < flushes < events / 2, f"{flushes} DOM passes for {events} events"
    report(
        f"2,000-node tree running ({events} events streamed in {flushes} DOM passes): longest "
        f"frame gap "
        f"{gaps['max']:.0f} ms ({gaps['long']} gaps > 100 ms), a click answered in "
        f"{answer * 1000:.0f} ms (Playwright) / in-page {', '.join(f'{t:.0f}' for t in in_page)} "
        f"ms, {script:.0f} ms of script on events"
    )
    assert page.evaluate(DOM_STATES) == final_states(
        stub.GetOperation(executive_pb2.GetOperationRequest(name=f"operations/{op}"))
    )
    assert errors.messages == []
    page.close()


# The longest gap between animation frames (their timestamps), and how many exceed 100 ms.
FRAME_GAPS = """() => { const gaps = (window.__gaps = {max: 0, long: 0});
  let last = performance.now();
  const tick = (now) => { const gap = now - last; last = now;
    gaps.max = Math.max(gaps.max, gap); if (gap > 100) gaps.long++;
    requestAnimationFrame(tick); };
  requestAnimationFrame(tick); }"""
# Clicks node `id` from a task queued behind the stream's messages; resolves, once its details
# are drawn and a frame has followed, to the ms since it was queued.
CLICK_IN_PAGE = """(id) => new Promise((resolve, reject) => { const queued = performance.now();
  setTimeout(() => {
    document.querySelector(`g.node[data-node-id='${id}']`)
      .dispatchEvent(new MouseEvent('click', {bubbles: true}));
    const title = document.querySelector('#details h2')?.textContent;
    if (title !== `echo ${id - 1}`) reject(new Error(`details show ${title}, not echo ${id - 1}`));
    requestAnimationFrame(() => resolve(performance.now() - queued)); }, 0); })"""


def test_breakpoint_and_continue(browser: Any, web: ServerProcess, stub: Any) -> None:
    """A breakpoint set from the node panel suspends before the node; Continue finishes."""
    op = create(web, trees.naps(3, 0.05))
    page, errors = open_operation(browser, web, op)
    page.click("g.node[data-node-id='3']")
    page.check("#break-BEFORE")
    page.wait_for_function(
        f"fetch('/api/operations/{op}/breakpoints').then(r => r.json()).then(b => b.length == 1)"
    )
    start(stub, op)
    wait_operation_state(page, "SUSPENDED", timeout=60_000)
    page.wait_for_selector("#suspended-at:has-text('nap 2')")
    assert page.get_attribute("g.node[data-node-id='2']", "data-state") == "SUCCEEDED"
    assert page.get_attribute("g.node[data-node-id='3']", "data-state") not in (
        "RUNNING",
        "SUCCEEDED",
    )
    assert page.is_enabled("#btn-step") and page.is_disabled("#btn-suspend")
    page.click("#btn-continue")
    wait_operation_state(page, "SUCCEEDED", timeout=60_000)
    assert errors.messages == []
    page.close()


def test_per_node_profile_across_runs(browser: Any, web: ServerProcess, stub: Any) -> None:
    """A node's durations across the finished runs of the same tree, with a histogram."""
    runs = []
    for _ in range(3):
        op = create(web, trees.naps(2, 0.02, name="profiled"))
        start(stub, op)
        stub.WaitOperation(executive_pb2.WaitOperationRequest(name=f"operations/{op}"), timeout=60)
        runs.append(op)
    page, errors = open_operation(browser, web, runs[-1])
    page.click("g.node[data-node-id='2']")
    page.click("#details .profile button")
    page.wait_for_selector("#details .profile:has-text('3 runs of 3')", timeout=30_000)
    assert page.locator("#details .profile svg rect").count() == 12
    assert errors.messages == []
    page.close()


def test_breakpoint_marks_and_step_next_continue(
    browser: Any, web: ServerProcess, stub: Any
) -> None:
    """The graph marks a node's breakpoints (BEFORE on the box's left edge, AFTER on its
    right); Step runs to the next node boundary, Next over the node's subtree, Continue on."""
    op = create(web, trees.naps(3, 0.05))
    page, errors = open_operation(browser, web, op)
    assert page.locator("g.node circle.bp").count() == 0
    page.click("g.node[data-node-id='2']")
    page.check("#break-BEFORE")
    page.wait_for_selector("g.node[data-node-id='2'] circle.bp-before")
    page.check("#break-AFTER")
    page.wait_for_selector("g.node[data-node-id='2'] circle.bp-after")
    page.uncheck("#break-AFTER")
    page.wait_for_selector("g.node[data-node-id='2'] circle.bp-after", state="detached")
    assert page.locator("g.node circle.bp").count() == 1
    start(stub, op)
    page.wait_for_selector("#suspended-at:has-text('nap 1')", timeout=60_000)
    page.click("#btn-step")  # nap 1 runs; the next boundary is nap 2, SELECTED
    page.wait_for_selector("#suspended-at:has-text('nap 2')", timeout=60_000)
    assert page.get_attribute("g.node[data-node-id='2']", "data-state") == "SUCCEEDED"
    page.click("#btn-next")  # a Task has no subtree: Next stops at the next node too
    page.wait_for_selector("#suspended-at:has-text('nap 3')", timeout=60_000)
    page.click("#btn-continue")
    wait_operation_state(page, "SUCCEEDED", timeout=60_000)
    assert errors.messages == []
    page.close()

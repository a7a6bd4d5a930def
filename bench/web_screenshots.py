"""`make screenshots`: the web view's pages as PNGs (for docs/web.md), from a real run.

Starts the robot skill server, an executive with the PyBullet world and `btexec web`, runs the
pick-and-place tree, and saves, in headless chromium (Debian's, as the browser tests use):
the operations page, the operation mid-run with the world panel, and a replay.

    .venv/bin/python bench/web_screenshots.py docs/img
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "examples"))

import grpc  # noqa: E402
from btexec.client import connect  # noqa: E402
from btexec.client.tree import as_tree  # noqa: E402
from btexec.v1 import executive_pb2, executive_pb2_grpc  # noqa: E402

from tests.support.processes import executive_argv, skill_server_argv, started  # noqa: E402
from tests.web.browser import CHROMIUM, CHROMIUM_ARGS, web_process  # noqa: E402

VIEWPORT = {"width": 1400, "height": 900}


def main(out: Path) -> int:
    import pick_and_place  # type: ignore[import-not-found]
    from playwright.sync_api import sync_playwright

    out.mkdir(parents=True, exist_ok=True)
    with (
        started(skill_server_argv("robot.py")) as robot,
        started(executive_argv(robot.address), ready_timeout=60) as executive,
        web_process(executive.address) as web,
        grpc.insecure_channel(executive.address) as channel,
        sync_playwright() as playwright,
        tempfile.TemporaryDirectory() as snapshots,
    ):
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        solution = connect(executive.address)
        cell = pick_and_place.Cell.read(executive.address)
        tree = as_tree(pick_and_place.build_tree(solution.skills, cell, Path(snapshots))).proto()
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_page(viewport=VIEWPORT)
        name = stub.CreateOperation(executive_pb2.CreateOperationRequest(behavior_tree=tree)).name
        op = name.removeprefix("operations/")
        page.goto(f"{web.address}/operations/{op}")
        page.wait_for_selector("main[data-ready=true]")
        page.wait_for_function("window.__btexec.frames >= 1", timeout=60_000)
        stub.StartOperation(executive_pb2.StartOperationRequest(name=name))
        page.wait_for_function("window.__btexec.events >= 120", timeout=120_000)
        page.click("g.node[data-state=RUNNING] >> nth=-1")
        page.wait_for_function("window.__btexec.frames >= 5")
        page.screenshot(path=str(out / "web-operation-live.png"))
        page.wait_for_selector("main[data-operation-state=SUCCEEDED]", timeout=240_000)
        page.wait_for_selector("#stream-status:has-text('run ended')")
        events = page.evaluate("window.__btexec.events")
        page.evaluate(
            "(n) => { const s = document.getElementById('replay'); s.value = n;"
            " s.dispatchEvent(new Event('input')); }",
            events * 2 // 5,
        )
        page.screenshot(path=str(out / "web-replay.png"))
        # More rows for the operations page: one cancelled mid-run, one waiting to start.
        for cancel in (True, False):
            extra = stub.CreateOperation(executive_pb2.CreateOperationRequest(behavior_tree=tree))
            if cancel:
                stub.StartOperation(executive_pb2.StartOperationRequest(name=extra.name))
                stub.CancelOperation(executive_pb2.CancelOperationRequest(name=extra.name))
                stub.WaitOperation(executive_pb2.WaitOperationRequest(name=extra.name))
        page.goto(f"{web.address}/")
        page.wait_for_selector(f"tr[data-operation='{op}']")
        page.screenshot(path=str(out / "web-operations.png"))
        page.goto(f"{web.address}/skills")
        page.wait_for_selector("tr[data-skill]")
        page.screenshot(path=str(out / "web-skills.png"))
        browser.close()
    for file in sorted(out.glob("web-*.png")):
        print(f"wrote {file}")
    return 0


if __name__ == "__main__":
    sys.exit(main(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/img")))

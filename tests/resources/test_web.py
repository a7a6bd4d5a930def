"""The web operation page shows a WAITING Task: its badge in the graph, and in the node's
panel what it waits for and who holds it (headless chromium against real processes)."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from btexec.client import BT
from btexec.client.solution import Solution

from tests.resources.conftest import S, drill, node_is, watch_until
from tests.support.processes import ServerProcess
from tests.web.browser import CHROMIUM, CHROMIUM_ARGS, PageErrors, require_chromium, web_process

pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    require_chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        chromium = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield chromium
        finally:
            chromium.close()


def test_the_operation_page_shows_the_waiting_task_and_its_holder(
    browser: Any, solution: Solution, executive: ServerProcess
) -> None:
    skills = solution.skills
    drill(solution, "stall", "move_joints")
    holding = solution.executive.run_async(
        BT.Task(skills.move_joints(named_pose="survey"), name="holder")
    )
    watch_until(executive.address, holding, node_is("holder", S.NODE_STATE_RUNNING))
    waiting = solution.executive.run_async(
        BT.Task(skills.move_joints(named_pose="home"), name="waiter")
    )
    watch_until(executive.address, waiting, node_is("waiter", S.NODE_STATE_WAITING))
    with web_process(executive.address) as web:
        page = browser.new_page()
        errors = PageErrors(page)
        page.goto(f"{web.address}/operations/{waiting.name.removeprefix('operations/')}")
        page.wait_for_selector("main[data-ready=true]", timeout=60_000)
        page.wait_for_selector("g.node[data-node-id='1'][data-state=WAITING]", timeout=60_000)
        page.click("g.node[data-node-id='1']")
        text = page.locator("#details pre.waiting").inner_text(timeout=30_000)
        assert text.startswith("waiting for arm 'panda' (slot arm) held by ")
        assert f"{holding.name} tree '{holding.tree.tree_id}' node 1 'holder'" in text
        assert page.locator("#details .badge.s-WAITING").count() >= 1
        drill(solution, "unstall", "move_joints")
        page.wait_for_selector("main[data-operation-state=SUCCEEDED]", timeout=60_000)
        assert errors.messages == []
        page.close()
    holding.wait(60)

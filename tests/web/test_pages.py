"""The operations and skills pages in real headless chromium: new operations appear without a
reload, newest first, the state filter, skills with their servers' health, starting a tree
(errors inline), no console errors on any page."""

from __future__ import annotations

from typing import Any

import pytest

from tests.support.processes import ServerProcess
from tests.web import trees
from tests.web.browser import PageErrors
from tests.web.test_operation_page import create

pytestmark = pytest.mark.timeout(300)


def test_operations_page_lists_new_operations_live(browser: Any, web: ServerProcess) -> None:
    page = browser.new_page()
    errors = PageErrors(page)
    page.goto(f"{web.address}/")
    page.wait_for_selector("#status:has-text('operations')", timeout=60_000)
    first = create(web, trees.long_nap(1))
    page.wait_for_selector(f"tr[data-operation='{first}'][data-state=ACCEPTED]", timeout=30_000)
    second = create(web, trees.long_nap(1))
    page.wait_for_selector(f"tr[data-operation='{second}']", timeout=30_000)
    order = page.eval_on_selector_all(
        "tr[data-operation]", "rs => rs.map(r => r.dataset.operation)"
    )
    assert order.index(second) < order.index(first), "newest first"
    page.select_option("#state-filter", "SUCCEEDED")
    page.wait_for_selector(f"tr[data-operation='{first}']", state="detached", timeout=30_000)
    states = page.eval_on_selector_all("tr[data-operation]", "rs => rs.map(r => r.dataset.state)")
    assert set(states) <= {"SUCCEEDED"}
    page.select_option("#state-filter", "ACCEPTED")
    page.wait_for_selector(f"tr[data-operation='{first}']", timeout=30_000)
    page.click(f"tr[data-operation='{first}'] a")
    page.wait_for_selector("main[data-ready=true][data-operation-state=ACCEPTED]", timeout=30_000)
    assert errors.messages == []
    page.close()


def test_skills_page_and_starting_a_tree(browser: Any, web: ServerProcess) -> None:
    page = browser.new_page()
    errors = PageErrors(page)
    page.goto(f"{web.address}/skills")
    page.wait_for_selector("tr[data-skill=sleep]", timeout=60_000)
    assert "seconds: double" in page.inner_text("tr[data-skill=sleep]")
    assert "SERVING" in page.inner_text("#servers")
    # A bad tree: the executive's own message, inline.
    page.set_input_files(
        "#tree-file",
        files=[{"name": "bad.json", "mimeType": "application/json", "buffer": b'{"root": {}}'}],
    )
    page.click("#start-file")
    page.wait_for_selector("#start-error:not(:empty)", timeout=30_000)
    assert page.inner_text("#start-error")
    text = trees.naps(2, 0.01).encode()
    page.set_input_files(
        "#tree-file", files=[{"name": "naps.json", "mimeType": "application/json", "buffer": text}]
    )
    page.click("#start-file")
    page.wait_for_selector("main[data-operation-state=SUCCEEDED]", timeout=60_000)
    page.goto(f"{web.address}/skills")
    page.wait_for_selector("#example option", state="attached", timeout=30_000)
    page.select_option("#example", "greet.json")
    page.click("#start-example")
    page.wait_for_selector("main[data-operation-state=SUCCEEDED]", timeout=60_000)
    # Console errors: the refused tree's 400 is an answer the page shows, not an error it logs.
    assert [m for m in errors.messages if "400 (Bad Request)" not in m] == []
    page.close()

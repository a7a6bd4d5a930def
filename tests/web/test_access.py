"""Access with tokens in real headless chromium: the page asks for a token, keeps it in an
HttpOnly cookie and passes it to the executive; a viewer sees everything with every control
disabled; an operator's controls follow the operation's state."""

from __future__ import annotations

import json
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from btexec.server.security.tokens import token_digest

from tests.support.processes import ServerProcess, executive_argv, started
from tests.web import trees
from tests.web.browser import PageErrors, web_process

pytestmark = pytest.mark.timeout(300)
VIEWER, OPERATOR = "viewer-token-0123456789abcdef", "operator-token-0123456789abcdef"


@pytest.fixture(scope="module")
def guarded(skills: ServerProcess, tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """An executive that requires tokens (plaintext on loopback), and its web view's URL."""
    file: Path = tmp_path_factory.mktemp("tokens") / "tokens"
    file.write_text(f"viewer vera {token_digest(VIEWER)}\noperator otto {token_digest(OPERATOR)}\n")
    argv = executive_argv(skills.address, extra=["--no-world", "--tokens", str(file)])
    with started(argv) as executive, web_process(executive.address) as web:
        yield web.address


def _accepted_operation(base: str) -> str:
    body = json.dumps({"text": trees.long_nap(1), "format": "json", "start": False}).encode()
    request = urllib.request.Request(
        f"{base}/api/operations",
        body,
        {"content-type": "application/json", "cookie": f"btexec_session={OPERATOR}"},
    )
    with urllib.request.urlopen(request, timeout=30) as answer:
        return str(json.load(answer)["id"])


def _sign_in(browser: Any, base: str, token: str) -> tuple[Any, Any, PageErrors]:
    context = browser.new_context()
    page = context.new_page()
    errors = PageErrors(page)
    page.goto(f"{base}/")
    page.fill("input[name=token]", token)
    page.click("header button[type=submit]")
    page.wait_for_selector("body[data-role]", timeout=30_000)
    return context, page, errors


def test_a_wrong_token_is_refused_inline(browser: Any, guarded: str) -> None:
    context = browser.new_context()
    page = context.new_page()
    page.goto(f"{guarded}/")
    page.fill("input[name=token]", "not-a-token")
    page.click("header button[type=submit]")
    page.wait_for_selector("header .session .error:not(:empty)", timeout=30_000)
    assert context.cookies() == []
    context.close()


def test_viewer_sees_everything_with_controls_disabled(browser: Any, guarded: str) -> None:
    op = _accepted_operation(guarded)
    context, page, errors = _sign_in(browser, guarded, VIEWER)
    cookie = next(c for c in context.cookies() if c["name"] == "btexec_session")
    assert cookie["httpOnly"] and "btexec_session" not in page.evaluate("document.cookie")
    page.wait_for_selector(f"tr[data-operation='{op}']", timeout=30_000)
    page.goto(f"{guarded}/operations/{op}")
    page.wait_for_selector("main[data-ready=true][data-operation-state=ACCEPTED]")
    for action in ("start", "suspend", "resume", "cancel", "rerun"):
        assert page.is_disabled(f"#btn-{action}"), action
    page.goto(f"{guarded}/skills")
    page.wait_for_selector("tr[data-skill=sleep]", timeout=30_000)
    assert page.is_disabled("#start-example")
    assert [m for m in errors.messages if "401" not in m] == []
    context.close()


def test_operator_controls_follow_the_state(browser: Any, guarded: str) -> None:
    op = _accepted_operation(guarded)
    context, page, errors = _sign_in(browser, guarded, OPERATOR)
    page.goto(f"{guarded}/operations/{op}")
    page.wait_for_selector("main[data-ready=true][data-operation-state=ACCEPTED]")
    assert page.is_enabled("#btn-start") and page.is_disabled("#btn-cancel")
    page.click("#btn-start")
    page.wait_for_selector("main[data-operation-state=SUCCEEDED]", timeout=60_000)
    assert page.is_enabled("#btn-rerun")
    assert [m for m in errors.messages if "401" not in m] == []
    context.close()

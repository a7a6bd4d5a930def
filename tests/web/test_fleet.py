"""The fleet page (`btexec web --fleet-db`) in real headless chromium, over a real PostgreSQL
server (tests/support/postgres.py) shared by real executives of different cells, each with
its own `btexec web`: every cell's operations appear live, filtered by cell and state, each
cell's health is shown (a kill -9 shows as down, a restart as back, with its interrupted
operation ended), and an operation's link opens its page on its own cell's web view. Bad
flags and filters get one clear error.
"""

from __future__ import annotations

import json
import signal
import subprocess
import urllib.error
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest

from tests.support.postgres import (  # noqa: F401 (postgres_server: a fixture)
    PostgresServer,
    postgres_cluster,
    postgres_server,
)
from tests.support.processes import BTEXEC, ServerProcess, started
from tests.web import trees
from tests.web.browser import PageErrors, web_process
from tests.web.test_operation_page import create

pytestmark = pytest.mark.timeout(300)


def serve_cell(url: str, cell: str, skills: str) -> list[str]:
    return [
        BTEXEC, "serve", "--listen", "127.0.0.1:0", "--db", url, "--cell", cell,
        "--no-world", "--skill-server", skills,
    ]  # fmt: skip


@dataclass
class Cell:
    name: str
    executive: ServerProcess
    web: ServerProcess


@pytest.fixture(scope="module")
def record(postgres_server: PostgresServer) -> str:  # noqa: F811 (the fixture above)
    return postgres_server.create_database()


@pytest.fixture(scope="module")
def cells(record: str, skills: ServerProcess) -> Iterator[dict[str, Cell]]:
    """Two cells on the one record, each an executive with its own web view."""
    with (
        started(serve_cell(record, "cell-a", skills.address), ready_timeout=60) as a,
        started(serve_cell(record, "cell-b", skills.address), ready_timeout=60) as b,
        web_process(a.address) as web_a,
        web_process(b.address) as web_b,
    ):
        yield {"cell-a": Cell("cell-a", a, web_a), "cell-b": Cell("cell-b", b, web_b)}


def fleet_argv(record: str, *links: str) -> list[str]:
    argv = [BTEXEC, "web", "--listen", "127.0.0.1:0", "--fleet-db", record]
    for link in links:
        argv += ["--cell-web", link]
    return argv


@pytest.fixture(scope="module")
def fleet(record: str, cells: dict[str, Cell]) -> Iterator[ServerProcess]:
    links = [f"{c.name}={c.web.address}" for c in cells.values()]
    with started(fleet_argv(record, *links)) as server:
        yield server


def start(web: ServerProcess, text: str) -> str:
    """A started operation, through the cell's own web view; its id."""
    op = create(web, text)
    request = urllib.request.Request(f"{web.address}/api/operations/{op}/start", b"{}",
                                     {"content-type": "application/json"})  # fmt: skip
    with urllib.request.urlopen(request, timeout=30):
        return op


def wait_cell(page: Any, cell: str, health: str, connected: bool) -> None:
    page.wait_for_selector(
        f"tr[data-cell='{cell}'][data-health={health}][data-connected={str(connected).lower()}]",
        timeout=60_000,
    )


def test_every_cells_operations_live_with_health_and_links(
    browser: Any, fleet: ServerProcess, cells: dict[str, Cell]
) -> None:
    page = browser.new_page()
    errors = PageErrors(page)
    page.goto(f"{fleet.address}/")
    for name in cells:
        wait_cell(page, name, "SERVING", True)
    # New operations of both cells appear without a reload, each with its cell.
    a_op = create(cells["cell-a"].web, trees.long_nap(1))
    b_op = start(cells["cell-b"].web, trees.naps(1, 0.01))
    page.wait_for_selector(
        f"#operations tr[data-operation='{a_op}'][data-cell=cell-a][data-state=ACCEPTED]",
        timeout=30_000,
    )
    page.wait_for_selector(
        f"#operations tr[data-operation='{b_op}'][data-cell=cell-b][data-state=SUCCEEDED]",
        timeout=60_000,
    )
    order = page.eval_on_selector_all(
        "#operations tr[data-operation]", "rs => rs.map(r => r.dataset.operation)"
    )
    assert order.index(b_op) < order.index(a_op), "newest first"
    # cell-a's ACCEPTED operation counts among its live operations.
    assert "1 ACCEPTED" in page.inner_text("#cells tr[data-cell=cell-a]")
    # The filters: one cell, then one state.
    page.select_option("#cell-filter", "cell-b")
    page.wait_for_selector(f"tr[data-operation='{a_op}']", state="detached", timeout=30_000)
    cells_shown = page.eval_on_selector_all(
        "#operations tr[data-operation]", "rs => rs.map(r => r.dataset.cell)"
    )
    assert set(cells_shown) == {"cell-b"}
    page.select_option("#cell-filter", "")
    page.select_option("#state-filter", "ACCEPTED")
    page.wait_for_selector(f"tr[data-operation='{b_op}']", state="detached", timeout=30_000)
    page.wait_for_selector(f"tr[data-operation='{a_op}']", timeout=30_000)
    # A state change made on the cell shows up here: start cell-a's operation.
    page.select_option("#state-filter", "")
    request = urllib.request.Request(
        f"{cells['cell-a'].web.address}/api/operations/{a_op}/start",
        b"{}",
        {"content-type": "application/json"},
    )
    urllib.request.urlopen(request, timeout=30).close()
    page.wait_for_selector(f"tr[data-operation='{a_op}'][data-state=SUCCEEDED]", timeout=60_000)
    # The link opens the operation on its own cell's web view.
    href = page.get_attribute(f"tr[data-operation='{a_op}'] a", "href")
    assert href == f"{cells['cell-a'].web.address}/operations/{a_op}"
    page.click(f"tr[data-operation='{a_op}'] a")
    page.wait_for_selector("main[data-ready=true][data-operation-state=SUCCEEDED]", timeout=30_000)
    assert page.url == href
    assert errors.messages == []
    page.close()


def test_a_killed_executive_shows_down_and_its_restart_ends_its_run(
    browser: Any,
    record: str,
    fleet: ServerProcess,
    cells: dict[str, Cell],
    skills: ServerProcess,
) -> None:
    """kill -9 of cell-c's executive: the page shows it unreachable and disconnected from the
    record while its run still reads RUNNING and the other cells stay SERVING; a new
    executive for cell-c ends that run (executive restarted) and the cell is back."""
    argv = serve_cell(record, "cell-c", skills.address)
    page = browser.new_page()
    errors = PageErrors(page)
    with started(argv, ready_timeout=60) as c, web_process(c.address) as web_c:
        op = start(web_c, trees.long_nap(600))
        page.goto(f"{fleet.address}/")
        wait_cell(page, "cell-c", "SERVING", True)
        page.wait_for_selector(f"tr[data-operation='{op}'][data-state=RUNNING]", timeout=60_000)
        c.process.send_signal(signal.SIGKILL)
        c.process.wait(30)
        wait_cell(page, "cell-c", "UNREACHABLE", False)
        assert page.get_attribute(f"tr[data-operation='{op}']", "data-state") == "RUNNING"
        for name in cells:
            wait_cell(page, name, "SERVING", True)
        with started(argv, ready_timeout=60):
            wait_cell(page, "cell-c", "SERVING", True)
            page.wait_for_selector(f"tr[data-operation='{op}'][data-state=FAILED]", timeout=60_000)
            assert "restarted" in page.inner_text(f"tr[data-operation='{op}']")
    assert errors.messages == []
    page.close()


def _status(url: str) -> tuple[int, dict[str, Any]]:
    try:
        with urllib.request.urlopen(url, timeout=30) as answer:
            return answer.status, json.load(answer)
    except urllib.error.HTTPError as error:
        return error.code, json.load(error)


def test_bad_filters_flags_and_records_get_one_clear_error(
    fleet: ServerProcess,
    postgres_server: PostgresServer,  # noqa: F811
) -> None:
    status, body = _status(f"{fleet.address}/api/fleet?state=BOGUS")
    assert status == 400 and "unknown state 'BOGUS'" in body["error"]
    assert "RUNNING" in body["error"]
    # Flags: one line naming the value, exit 2.
    for extra, expected in (
        (["--fleet-db", "postgresql://a b"], "--fleet-db"),
        (["--fleet-db", postgres_server.url(), "--cell-web", "nowhere"], "--cell-web 'nowhere'"),
    ):
        done = subprocess.run(
            [BTEXEC, "web", "--listen", "127.0.0.1:0", *extra],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert done.returncode == 2, done.stderr
        assert expected in done.stderr and len(done.stderr.strip().splitlines()) == 1
    # A database that holds no fleet record, then one that does not exist: the page says so
    # (HTTP 502 naming it) and the web process keeps serving.
    empty = postgres_server.create_database()
    with started(fleet_argv(empty)) as web:
        status, body = _status(f"{web.address}/api/fleet")
        assert status == 502 and "holds no btexec record" in body["error"]
        with started(fleet_argv(postgres_server.url("nowhere"))) as lost:
            status, body = _status(f"{lost.address}/api/fleet")
            assert status == 502 and "nowhere" in body["error"]
            assert lost.stop() == 0  # SIGTERM: a clean stop
        assert web.process.poll() is None


def test_the_page_says_when_the_record_is_down_and_recovers(
    browser: Any, skills: ServerProcess
) -> None:
    """PostgreSQL stopped under an open page (a cluster of its own): the page says it cannot
    read the record, keeps its stream, and lists the fleet again once the server is back."""
    with postgres_cluster() as server:
        url = server.create_database()
        with (
            started(serve_cell(url, "cell-x", skills.address), ready_timeout=60) as x,
            web_process(x.address) as web_x,
            started(fleet_argv(url, f"cell-x={web_x.address}")) as fleet_web,
        ):
            op = start(web_x, trees.naps(1, 0.01))
            page = browser.new_page()
            errors = PageErrors(page)
            page.goto(f"{fleet_web.address}/")
            page.wait_for_selector(f"tr[data-operation='{op}'][data-state=SUCCEEDED]",
                                   timeout=60_000)  # fmt: skip
            server.stop("fast")
            page.wait_for_selector("body[data-ready=error]", timeout=60_000)
            assert "record: cannot" in page.inner_text("#status")
            assert fleet_web.process.poll() is None
            server.start()
            page.wait_for_selector("body[data-ready=true]", timeout=60_000)
            page.wait_for_selector(f"tr[data-operation='{op}'][data-state=SUCCEEDED]",
                                   timeout=60_000)  # fmt: skip
            wait_cell_health(page, "cell-x", "SERVING")
            assert errors.messages == []
            page.close()


def wait_cell_health(page: Any, cell: str, health: str) -> None:
    page.wait_for_selector(f"tr[data-cell='{cell}'][data-health={health}]", timeout=60_000)

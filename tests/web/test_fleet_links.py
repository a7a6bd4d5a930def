"""`--cell-web`: CELL=URL entries win over a {cell} template; anything else is one clear
error naming the value; and streams of one filter share one snapshot (unit tests; the page
itself is tested in test_fleet.py against real processes)."""

from __future__ import annotations

import asyncio
import re

import pytest
from btexec.server.web.fleet import CellLinks, CellLinksError


def test_entries_win_over_the_template_and_trailing_slashes_go() -> None:
    links = CellLinks.parse(
        ["cell-a=http://127.0.0.1:8081/", "https://{cell}.btexec.example", "b.2=https://x:1"]
    )
    assert links.web("cell-a") == "http://127.0.0.1:8081"
    assert links.web("cell-b") == "https://cell-b.btexec.example"
    assert links.web("b.2") == "https://x:1"


def test_no_links_means_no_link() -> None:
    assert CellLinks.parse([]).web("cell-a") is None


@pytest.mark.parametrize(
    ("values", "message"),
    [
        (["nowhere"], "--cell-web 'nowhere': give CELL=http(s)://HOST[:PORT] or a URL with {cell}"),
        (["cell-a=ftp://x"], "--cell-web 'cell-a=ftp://x': the URL must be http(s)://"),
        (["{cell}.example"], "--cell-web '{cell}.example'"),
        (["http://{cell}.a", "http://{cell}.b"], "two templates"),
    ],
)
def test_bad_values_are_named(values: list[str], message: str) -> None:
    with pytest.raises(CellLinksError, match=re.escape(message)):
        CellLinks.parse(values)


async def test_pages_streaming_one_filter_share_one_snapshot() -> None:
    """Twenty streams asking at once cost one snapshot; another filter costs its own."""
    from btexec.server.web.fleet import SharedSnapshots

    made: list[tuple[list[int], str]] = []

    async def make(states: list[int], cell: str) -> dict[str, object]:
        made.append((states, cell))
        await asyncio.sleep(0)
        return {"cell": cell, "states": states}

    shared = SharedSnapshots(make)
    texts = await asyncio.gather(*(shared.text([2, 1], "cell-a") for _ in range(20)))
    assert made == [([1, 2], "cell-a")]
    assert set(texts) == {'{"cell":"cell-a","states":[1,2]}'}
    await shared.text([], "cell-b")
    assert made[-1] == ([], "cell-b") and len(made) == 2

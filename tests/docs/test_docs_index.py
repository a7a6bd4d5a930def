"""docs/README.md is the index: it links every document under docs/, every relative link in
it resolves, and README.md points to it."""

from __future__ import annotations

import re
from pathlib import Path

from tests.support.processes import REPO

INDEX = REPO / "docs" / "README.md"
LINK = re.compile(r"\]\(([^)#]+)(?:#[^)]*)?\)")


def links(path: Path) -> set[Path]:
    """The files the Markdown at path links to (relative links only), resolved."""
    found = set()
    for target in LINK.findall(path.read_text()):
        if "://" not in target:
            found.add((path.parent / target).resolve())
    return found


def test_every_document_is_linked_from_the_index() -> None:
    linked = links(INDEX)
    documents = {p.resolve() for p in (REPO / "docs").rglob("*.md")} - {INDEX.resolve()}
    missing = sorted(str(p.relative_to(REPO)) for p in documents - linked)
    assert not missing, f"docs/README.md does not link {missing}"


def test_every_link_of_the_index_exists() -> None:
    broken = sorted(str(p) for p in links(INDEX) if not p.exists())
    assert not broken, f"docs/README.md links missing files: {broken}"


def test_every_api_file_is_in_the_index() -> None:
    protos = {p.resolve() for p in (REPO / "protos" / "btexec" / "v1").glob("*.proto")}
    missing = sorted(p.name for p in protos - links(INDEX))
    assert not missing, f"docs/README.md's API table lacks {missing}"


def test_the_readme_points_to_the_index() -> None:
    assert (REPO / "docs" / "README.md").resolve() in links(REPO / "README.md")

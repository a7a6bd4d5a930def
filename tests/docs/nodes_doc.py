"""docs/nodes.md's reference blocks, generated from behavior_tree.proto's comments.

Each `<!-- proto NAME -->` ... `<!-- end proto -->` block of the doc is the proto's own
comment of NAME (a node kind's message, or an enum) with its fields' or values' comments.
`.venv/bin/python -m tests.docs.nodes_doc` rewrites the blocks from the proto;
tests/docs/test_nodes_doc.py fails when they differ, so the doc and the proto cannot drift.
"""

from __future__ import annotations

import re
import sys

from btexec.v1 import behavior_tree_pb2 as bt_pb2
from google.protobuf.descriptor import Descriptor, EnumDescriptor

from tests.docs.proto_comments import comment
from tests.support.processes import REPO

DOC = REPO / "docs" / "nodes.md"
BLOCK = re.compile(r"(<!-- proto (\S+) -->\n)(.*?)(<!-- end proto -->)", re.DOTALL)


def node_kinds() -> dict[str, Descriptor]:
    """Node.kind's members: field name ("sequence") -> its message."""
    kind = bt_pb2.Node.DESCRIPTOR.oneofs_by_name["kind"]
    return {f.name: f.message_type for f in kind.fields if f.message_type is not None}


def _one_line(text: str) -> str:
    return " ".join(text.split()) or "(no comment)"


def _quote(text: str) -> str:
    return "\n".join(f"> {line}" if line else ">" for line in text.splitlines())


def _rows(descriptor: Descriptor, prefix: str = "") -> list[str]:
    rows: list[str] = []
    for field in descriptor.fields:
        rows.append(f"| `{prefix}{field.name}` | {_one_line(comment(field.full_name))} |")
    for nested in descriptor.nested_types:
        if not nested.GetOptions().map_entry:
            rows.append(f"| `{prefix}{nested.name}` | {_one_line(comment(nested.full_name))} |")
            rows += _rows(nested, f"{prefix}{nested.name}.")
    for enum in descriptor.enum_types:
        rows += _enum_rows(enum, f"{prefix}{enum.name}.")
    return rows


def _enum_rows(enum: EnumDescriptor, prefix: str = "") -> list[str]:
    scope = enum.full_name.rpartition(".")[0]
    return [
        f"| `{prefix}{value.name}` | {_one_line(comment(f'{scope}.{value.name}'))} |"
        for value in enum.values
    ]


def render(full_name: str) -> str:
    """The generated text of one block."""
    pool = bt_pb2.DESCRIPTOR.pool
    try:
        descriptor: Descriptor | EnumDescriptor = pool.FindMessageTypeByName(full_name)
        rows = _rows(descriptor)  # type: ignore[arg-type]
        header = "| field | meaning (from the proto) |"
    except KeyError:
        descriptor = pool.FindEnumTypeByName(full_name)
        rows = _enum_rows(descriptor)
        header = "| value | meaning (from the proto) |"
    text = f"From `behavior_tree.proto`, `{full_name}`:\n\n{_quote(comment(full_name))}\n"
    if rows:
        text += f"\n{header}\n|---|---|\n" + "\n".join(rows) + "\n"
    return text


def regenerate(doc: str) -> str:
    """The doc with every proto block rendered anew."""
    return BLOCK.sub(lambda m: m.group(1) + render(m.group(2)) + m.group(4), doc)


def blocks(doc: str) -> list[str]:
    """The full names the doc has blocks for, in order."""
    return [match.group(2) for match in BLOCK.finditer(doc)]


if __name__ == "__main__":
    text = DOC.read_text()
    new = regenerate(text)
    DOC.write_text(new)
    print(f"{DOC}: {len(blocks(new))} blocks" + (" (changed)" if new != text else ""))
    sys.exit(0)

"""Pictures of a tree: Graphviz DOT, SVG (drawn here, no Graphviz needed) and Mermaid.

All three are drawn from the same NodeView walk; for an operation each node is
filled with its state's colour (the same palette as the terminal view) and
labelled with the state and, for a failure, the reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from xml.sax.saxutils import escape

from btexec.client.cli._common import failure_reason_name, node_state_name
from btexec.client.cli._model import NodeView, walk
from btexec.client.cli._view import STATE_FILLS
from btexec.v1 import behavior_tree_pb2 as bt

MAX_LINE = 42


def _clip(text: str, limit: int = MAX_LINE) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[: limit - 1] + "…"


def node_lines(view: NodeView) -> list[str]:
    """The label of a node: name, kind and detail, guard, state and failure."""
    lines = [_clip(view.title)]
    kind = view.kind + (f": {view.detail}" if view.detail else "")
    lines.append(_clip(kind))
    if view.guard:
        lines.append(_clip(f"if {view.guard}"))
    state = view.node.state
    if state:
        lines.append(node_state_name(state))
    if state == bt.NODE_STATE_FAILED and (view.node.failure_reason or view.node.failure_message):
        reason = failure_reason_name(view.node.failure_reason)
        lines.append(_clip(f"{reason}: {view.node.failure_message}"))
    return lines


def _fill(view: NodeView) -> str:
    return STATE_FILLS.get(view.node.state, "#ffffff")


def _ids(root: NodeView) -> dict[int, str]:
    """A picture id per node, unique even when trees in a file share node ids."""
    return {id(view): f"n{index}" for index, view in enumerate(walk(root))}


def _title(root: NodeView, caption: str) -> str:
    name = root.tree_name or root.title
    return f"{name} — {caption}" if caption else name


# ---------------------------------------------------------------- DOT


def _dot_quote(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def to_dot(root: NodeView, caption: str = "") -> str:
    ids = _ids(root)
    out = [
        "digraph btexec {",
        "  graph [rankdir=TB, fontname=Helvetica, labelloc=t, "
        f"label={_dot_quote(_title(root, caption))}];",
        '  node [shape=box, style="rounded,filled", fontname=Helvetica, fontsize=11];',
        '  edge [fontname=Helvetica, fontsize=9, color="#555555"];',
    ]
    for view in walk(root):
        label = "\\n".join(_dot_quote(line)[1:-1] for line in node_lines(view))
        out.append(f'  {ids[id(view)]} [label="{label}", fillcolor="{_fill(view)}"];')
    for view in walk(root):
        for edge in view.edges:
            attributes = []
            if edge.label:
                attributes.append(f"label={_dot_quote(_clip(edge.label, 30))}")
            if edge.condition:
                attributes.append("style=dashed")
            suffix = f" [{', '.join(attributes)}]" if attributes else ""
            out.append(f"  {ids[id(view)]} -> {ids[id(edge.child)]}{suffix};")
    out.append("}")
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------- Mermaid


def _mermaid_text(text: str) -> str:
    for plain, entity in (
        ("&", "#amp;"),
        ('"', "#quot;"),
        ("<", "#lt;"),
        (">", "#gt;"),
        ("|", "#124;"),
    ):
        text = text.replace(plain, entity)
    return text


def to_mermaid(root: NodeView, caption: str = "") -> str:
    ids = _ids(root)
    out = ["---", f"title: {_mermaid_text(_title(root, caption))}", "---", "flowchart TD"]
    classes: dict[str, list[str]] = {}
    for view in walk(root):
        label = "<br/>".join(_mermaid_text(line) for line in node_lines(view))
        out.append(f'  {ids[id(view)]}["{label}"]')
        state = view.node.state
        if state:
            classes.setdefault(node_state_name(state).lower(), []).append(ids[id(view)])
    for view in walk(root):
        for edge in view.edges:
            arrow = "-.->" if edge.condition else "-->"
            label = f"|{_mermaid_text(_clip(edge.label, 30))}|" if edge.label else ""
            out.append(f"  {ids[id(view)]} {arrow}{label} {ids[id(edge.child)]}")
    for name, members in classes.items():
        state = bt.NodeState.Value(f"NODE_STATE_{name.upper()}")
        out.append(f"  classDef {name} fill:{STATE_FILLS[state]},stroke:#555555")
        out.append(f"  class {','.join(members)} {name}")
    return "\n".join(out) + "\n"


# ---------------------------------------------------------------- SVG

CHAR_WIDTH = 6.6  # average advance of 11px sans-serif
LINE_HEIGHT = 15.0
PAD_X = 10.0
PAD_Y = 7.0
GAP_X = 18.0
GAP_Y = 46.0
MARGIN = 20.0
TITLE_HEIGHT = 30.0


@dataclass
class _Box:
    view: NodeView
    lines: list[str]
    width: float
    height: float
    depth: int
    span: float = 0.0  # width of the subtree under this box
    x: float = 0.0  # centre
    y: float = 0.0  # top
    children: list[_Box] = field(default_factory=list)


def _boxes(view: NodeView, depth: int) -> _Box:
    lines = node_lines(view)
    width = max(len(line) for line in lines) * CHAR_WIDTH + 2 * PAD_X
    box = _Box(view, lines, max(width, 80.0), len(lines) * LINE_HEIGHT + 2 * PAD_Y, depth)
    box.children = [_boxes(edge.child, depth + 1) for edge in view.edges]
    children = sum(child.span for child in box.children) + GAP_X * max(len(box.children) - 1, 0)
    box.span = max(box.width, children)
    return box


def _place(box: _Box, left: float, tops: list[float]) -> None:
    box.x = left + box.span / 2
    box.y = tops[box.depth]
    children = sum(child.span for child in box.children) + GAP_X * max(len(box.children) - 1, 0)
    cursor = left + (box.span - children) / 2
    for child in box.children:
        _place(child, cursor, tops)
        cursor += child.span + GAP_X


def _all(box: _Box) -> list[_Box]:
    found = [box]
    for child in box.children:
        found += _all(child)
    return found


def to_svg(root: NodeView, caption: str = "") -> str:
    """A standalone SVG: boxes coloured by state, labelled edges, a legend of the states."""
    top = _boxes(root, 0)
    boxes = _all(top)
    depth_heights: dict[int, float] = {}
    for box in boxes:
        depth_heights[box.depth] = max(depth_heights.get(box.depth, 0.0), box.height)
    tops = []
    cursor = MARGIN + TITLE_HEIGHT
    for depth in range(max(depth_heights) + 1):
        tops.append(cursor)
        cursor += depth_heights[depth] + GAP_Y
    _place(top, MARGIN, tops)
    states = sorted({box.view.node.state for box in boxes if box.view.node.state})
    legend_height = 30.0 if states else 0.0
    width = top.span + 2 * MARGIN
    title = _title(root, caption)
    width = max(width, len(title) * 8.0 + 2 * MARGIN, len(states) * 120.0 + 2 * MARGIN)
    height = cursor - GAP_Y + MARGIN + legend_height
    out = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width:.0f}" height="{height:.0f}" '
        f'viewBox="0 0 {width:.0f} {height:.0f}" font-family="Helvetica, Arial, sans-serif">',
        f"<title>{escape(title)}</title>",
        f'<rect width="{width:.0f}" height="{height:.0f}" fill="#ffffff"/>',
        f'<text x="{MARGIN}" y="{MARGIN + 14}" font-size="15" font-weight="bold">'
        f"{escape(title)}</text>",
        '<g stroke="#555555" fill="none" stroke-width="1.2">',
    ]
    labels = []
    for box in boxes:
        for edge, child in zip(box.view.edges, box.children, strict=True):
            x1, y1 = box.x, box.y + box.height
            x2, y2 = child.x, child.y
            middle = (y1 + y2) / 2
            dash = ' stroke-dasharray="5,4"' if edge.condition else ""
            out.append(
                f'<path d="M{x1:.1f},{y1:.1f} C{x1:.1f},{middle:.1f} {x2:.1f},{middle:.1f} '
                f'{x2:.1f},{y2 - 4:.1f}"{dash}/>'
            )
            out.append(
                f'<path d="M{x2 - 4:.1f},{y2 - 8:.1f} L{x2:.1f},{y2:.1f} L{x2 + 4:.1f},'
                f'{y2 - 8:.1f}" fill="#555555"/>'
            )
            if edge.label:
                text = _clip(edge.label, 30)
                lx, ly = (x1 + x2) / 2, middle
                w = len(text) * 5.6 + 6
                labels.append(
                    f'<rect x="{lx - w / 2:.1f}" y="{ly - 8:.1f}" width="{w:.1f}" height="13" '
                    f'fill="#ffffff" opacity="0.85"/>'
                    f'<text x="{lx:.1f}" y="{ly + 2:.1f}" font-size="9.5" text-anchor="middle" '
                    f'font-style="italic" fill="#444444">{escape(text)}</text>'
                )
    out.append("</g>")
    out += labels
    for box in boxes:
        left = box.x - box.width / 2
        stroke = "#b02a37" if box.view.node.state == bt.NODE_STATE_FAILED else "#555555"
        out.append(
            f'<g><rect x="{left:.1f}" y="{box.y:.1f}" width="{box.width:.1f}" '
            f'height="{box.height:.1f}" rx="7" fill="{_fill(box.view)}" stroke="{stroke}" '
            f'stroke-width="{2 if stroke != "#555555" else 1}"/>'
        )
        for index, line in enumerate(box.lines):
            y = box.y + PAD_Y + (index + 1) * LINE_HEIGHT - 4
            style = ' font-weight="bold"' if index == 0 else ' fill="#333333"'
            size = 11 if index == 0 else 10
            out.append(
                f'<text x="{box.x:.1f}" y="{y:.1f}" font-size="{size}" text-anchor="middle"'
                f"{style}>{escape(line)}</text>"
            )
        out.append("</g>")
    if states:
        y = height - MARGIN - 8
        x = MARGIN
        for state in states:
            out.append(
                f'<rect x="{x:.1f}" y="{y - 10:.1f}" width="14" height="14" rx="3" '
                f'fill="{STATE_FILLS.get(state, "#ffffff")}" stroke="#555555"/>'
                f'<text x="{x + 19:.1f}" y="{y + 1:.1f}" font-size="10">'
                f"{escape(node_state_name(state))}</text>"
            )
            x += 120
    out.append("</svg>")
    return "\n".join(out) + "\n"


RENDERERS = {"dot": to_dot, "svg": to_svg, "mermaid": to_mermaid}

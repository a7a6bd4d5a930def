"""How events and trees look at the terminal: one line per event, and rich's live tree.

Colours are per node state and shared with the pictures of `btexec graph`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from datetime import UTC, datetime

from btexec.client.cli._common import (
    failure_reason_name,
    node_state_name,
    operation_state_name,
)
from btexec.client.cli._model import NodeKey, NodeView, build, walk
from btexec.v1 import behavior_tree_pb2 as bt
from btexec.v1 import executive_pb2
from btexec.v1.enums import NODE_ENDS, OPERATION_ENDS
from rich.console import Group, RenderableType
from rich.text import Text
from rich.tree import Tree

S = bt.NodeState

# rich styles for the terminal.
STATE_STYLES: dict[int, str] = {
    S.NODE_STATE_UNSPECIFIED: "dim",
    S.NODE_STATE_ACCEPTED: "dim",
    S.NODE_STATE_SELECTED: "cyan",
    S.NODE_STATE_EVALUATING_CONDITION: "magenta",
    S.NODE_STATE_RUNNING: "bold yellow",
    S.NODE_STATE_SUCCEEDED: "green",
    S.NODE_STATE_FAILED: "bold red",
    S.NODE_STATE_SUSPENDED: "bold dark_orange",
    S.NODE_STATE_CANCELING: "yellow",
    S.NODE_STATE_CANCELED: "bright_black",
    S.NODE_STATE_WAITING: "bold bright_magenta",
}

# Fill colours for pictures (light, so black text stays readable).
STATE_FILLS: dict[int, str] = {
    S.NODE_STATE_UNSPECIFIED: "#ffffff",
    S.NODE_STATE_ACCEPTED: "#eceff1",
    S.NODE_STATE_SELECTED: "#cfe8fc",
    S.NODE_STATE_EVALUATING_CONDITION: "#e6dcf5",
    S.NODE_STATE_RUNNING: "#ffe69c",
    S.NODE_STATE_SUCCEEDED: "#b7e4c7",
    S.NODE_STATE_FAILED: "#f5b7b1",
    S.NODE_STATE_SUSPENDED: "#fdd4a8",
    S.NODE_STATE_CANCELING: "#e9e3c9",
    S.NODE_STATE_CANCELED: "#c8cdd2",
    S.NODE_STATE_WAITING: "#f9c6e6",
}

MARKS: dict[int, str] = {
    S.NODE_STATE_RUNNING: "▶",
    S.NODE_STATE_SUCCEEDED: "✔",
    S.NODE_STATE_FAILED: "✘",
    S.NODE_STATE_CANCELED: "■",
    S.NODE_STATE_CANCELING: "…",
    S.NODE_STATE_SUSPENDED: "⏸",
    S.NODE_STATE_SELECTED: "·",
    S.NODE_STATE_EVALUATING_CONDITION: "?",
    S.NODE_STATE_WAITING: "⧗",
}


@dataclass
class _NodeLive:
    state: int = S.NODE_STATE_ACCEPTED
    running_since: float | None = None
    elapsed: float | None = None
    reason: str = ""


@dataclass
class LiveTree:
    """The tree of one operation with each node's state, fed events, rendered by rich."""

    tree: bt.BehaviorTree
    operation: str
    view: NodeView = field(init=False)
    nodes: dict[NodeKey, _NodeLive] = field(default_factory=dict)
    operation_state: int = executive_pb2.OPERATION_STATE_ACCEPTED
    started: float = field(default_factory=time.monotonic)
    ended: float | None = None
    events: int = 0

    def __post_init__(self) -> None:
        self.view = build(self.tree)
        for node in walk(self.view):
            self.nodes[node.key] = _NodeLive(node.node.state or S.NODE_STATE_ACCEPTED)

    def apply(self, event: executive_pb2.NodeStateEvent) -> None:
        self.events += 1
        now = time.monotonic()
        if event.HasField("blackboard"):  # a write changes no state
            return
        if event.operation_state:
            self.operation_state = event.operation_state
            if event.operation_state == executive_pb2.OPERATION_STATE_RUNNING:
                self.started, self.ended = now, None
            elif event.operation_state in OPERATION_ENDS:
                self.ended = now
            return
        live = self.nodes.setdefault((event.tree_id, event.node_id), _NodeLive())
        live.state = event.new_state
        if event.new_state == S.NODE_STATE_RUNNING:
            live.running_since, live.elapsed, live.reason = now, None, ""
        elif event.new_state in NODE_ENDS and live.running_since is not None:
            live.elapsed = now - live.running_since
            live.running_since = None
        if event.new_state == S.NODE_STATE_FAILED:
            live.reason = f"{failure_reason_name(event.failure_reason)}: {event.failure_message}"
        elif event.new_state == S.NODE_STATE_WAITING:  # shown until it runs (RUNNING clears it)
            live.reason = event.failure_message

    @property
    def finished(self) -> int:
        return sum(1 for live in self.nodes.values() if live.state in NODE_ENDS)

    def elapsed(self) -> float:
        return (self.ended if self.ended is not None else time.monotonic()) - self.started

    def progress(self) -> str:
        return f"{self.finished}/{len(self.nodes)} nodes finished"

    def render(self) -> RenderableType:
        state = operation_state_name(self.operation_state)
        header = Text.assemble(
            (f"{self.operation} ", "bold"),
            (state, _OPERATION_STYLES.get(self.operation_state, "")),
            f"  {self.elapsed():.1f} s  {self.progress()}",
        )
        root = Tree(self._label(self.view, ""), guide_style="bright_black")
        self._grow(root, self.view)
        return Group(header, root)

    def _grow(self, branch: Tree, view: NodeView) -> None:
        for edge in view.edges:
            child = branch.add(self._label(edge.child, edge.label))
            self._grow(child, edge.child)

    def _label(self, view: NodeView, role: str) -> Text:
        live = self.nodes.get(view.key, _NodeLive())
        style = STATE_STYLES.get(live.state, "")
        text = Text()
        if role:
            text.append(f"{role}: ", style="italic bright_black")
        text.append(f"{MARKS.get(live.state, ' ')} ", style=style)
        text.append(view.title, style=style + (" bold" if "bold" not in style else ""))
        text.append(f" [{view.kind}]", style="bright_black")
        if view.detail:
            text.append(f" {view.detail}", style="bright_black")
        text.append(f"  {node_state_name(live.state)}", style=style)
        if live.running_since is not None:
            text.append(f" {time.monotonic() - live.running_since:.1f} s", style=style)
        elif live.elapsed is not None:
            text.append(f" {live.elapsed:.2f} s", style="bright_black")
        if live.reason:
            waiting = live.state == S.NODE_STATE_WAITING
            text.append(f"  {live.reason}", style=STATE_STYLES[live.state] if waiting else "red")
        return text


_OPERATION_STYLES: dict[int, str] = {
    executive_pb2.OPERATION_STATE_RUNNING: "bold yellow",
    executive_pb2.OPERATION_STATE_SUCCEEDED: "bold green",
    executive_pb2.OPERATION_STATE_FAILED: "bold red",
    executive_pb2.OPERATION_STATE_CANCELED: "bold bright_black",
    executive_pb2.OPERATION_STATE_CANCELING: "yellow",
    executive_pb2.OPERATION_STATE_SUSPENDED: "bold dark_orange",
    executive_pb2.OPERATION_STATE_SUSPENDING: "dark_orange",
}


def format_duration(seconds: float) -> str:
    return f"{seconds:.2f} s" if seconds < 60 else f"{int(seconds // 60)} min {seconds % 60:.0f} s"


def timestamp_text(value: object) -> str:
    """A Timestamp as local 'YYYY-MM-DD HH:MM:SS', or '-' when unset."""
    seconds = getattr(value, "seconds", 0)
    nanos = getattr(value, "nanos", 0)
    if not seconds and not nanos:
        return "-"
    moment = datetime.fromtimestamp(seconds + nanos / 1e9, tz=UTC).astimezone()
    return moment.strftime("%Y-%m-%d %H:%M:%S")

"""The cell's resources: what equipment exists, by name and type.

`btexec serve --resource TYPE=NAME` (repeatable) or `--resource-file FILE` describe the
cell; with neither, it is the PyBullet cell's (one Panda arm, its hand, the cameras), the
cell the world serves. Names are what Tasks bind skill slots to, and what holders and
waiters are reported by.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_.-]*\Z")


class CellError(ValueError):
    """A resource description that cannot be used; the message says which and why."""


@dataclass(frozen=True)
class CellResource:
    """One piece of equipment: `name` is unique in the cell, `type` what skills ask for."""

    name: str
    type: str
    description: str = ""

    def label(self) -> str:
        return f"{self.type} '{self.name}'"


PYBULLET_CELL: tuple[CellResource, ...] = (
    CellResource("panda", "arm", "the Franka Panda arm of the PyBullet world"),
    CellResource("panda_hand", "gripper", "the Panda's two-finger gripper"),
    CellResource("camera", "camera", "the world's cameras (scene, wrist, top), shared"),
)
"""The default cell: what btexec.world simulates (world.proto)."""


class Cell:
    """The resources of one cell, by name."""

    __slots__ = ("by_name",)

    def __init__(self, resources: Iterable[CellResource]) -> None:
        self.by_name: dict[str, CellResource] = {}
        for resource in resources:
            for what, text in (("name", resource.name), ("type", resource.type)):
                if not NAME.match(text):
                    raise CellError(f"resource {what} {text!r} must match [A-Za-z_][A-Za-z0-9_.-]*")
            if resource.name in self.by_name:
                raise CellError(f"resource '{resource.name}' is described twice")
            self.by_name[resource.name] = resource

    def of_type(self, type_: str) -> list[CellResource]:
        return [r for r in self.by_name.values() if r.type == type_]

    def describe(self) -> str:
        """Every resource, for error messages: "panda (arm), camera (camera)"."""
        return ", ".join(f"{r.name} ({r.type})" for r in self.by_name.values()) or "none"


def parse_flag(text: str) -> CellResource:
    """`--resource TYPE=NAME`, e.g. "arm=panda"."""
    type_, sep, name = text.partition("=")
    if not sep or not type_.strip() or not name.strip():
        raise CellError(f"--resource {text!r}: expected TYPE=NAME, e.g. arm=panda")
    return CellResource(name.strip(), type_.strip())


def load_file(path: str) -> list[CellResource]:
    """A resource file: JSON, {"resources": [{"name", "type", "description"?}, ...]}."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as error:
        raise CellError(f"--resource-file {path}: {error.strerror or error}") from None
    except json.JSONDecodeError as error:
        raise CellError(f"--resource-file {path}: not JSON: {error}") from None
    items = data.get("resources") if isinstance(data, dict) else None
    if not isinstance(items, list):
        raise CellError(f'--resource-file {path}: expected {{"resources": [...]}}')
    found = []
    for i, item in enumerate(items):
        where = f"--resource-file {path}: resources[{i}]"
        if not isinstance(item, dict):
            raise CellError(f"{where}: expected an object with name and type")
        unknown = sorted(set(item) - {"name", "type", "description"})
        if unknown:
            raise CellError(f"{where}: unknown field {unknown[0]!r} (name, type, description)")
        fields = {k: item.get(k, "") for k in ("name", "type", "description")}
        for key in ("name", "type"):
            if not isinstance(fields[key], str) or not fields[key]:
                raise CellError(f"{where}.{key}: missing or not a string")
        if not isinstance(fields["description"], str):
            raise CellError(f"{where}.description: not a string")
        found.append(CellResource(fields["name"], fields["type"], fields["description"]))
    return found


def cell_of(flags: Iterable[str], file: str = "") -> Cell:
    """The cell `btexec serve` describes: the flags and the file together, else the default."""
    resources = [parse_flag(text) for text in flags]
    if file:
        resources += load_file(file)
    return Cell(resources if resources or file else PYBULLET_CELL)

"""`btexec skills`: the skill catalog, with each skill's parameter and return fields.

Fields come from the message descriptors the skill servers publish, so the
catalog is exactly what a Task's parameters and a CEL expression can use.
"""

from __future__ import annotations

import argparse
import json
import sys

from btexec.server.commands._common import (
    EXIT_OK,
    Client,
    CommandError,
    add_command,
    any_to_json,
)
from btexec.v1 import skill_pb2
from google.protobuf import descriptor, descriptor_pool
from rich.console import Console
from rich.table import Table


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = add_command(sub, "skills", "list the skills and their fields", __doc__ or "", handle)
    parser.add_argument("skill", nargs="?", metavar="SKILL", help="show only this skill")
    parser.add_argument("--json", action="store_true", help="one JSON object per skill")


def handle(args: argparse.Namespace) -> int:
    client = Client.connect(args.address)
    try:
        skills = client.list_skills()
        pool = client.pool()
    finally:
        client.close()
    if args.skill:
        chosen = [s for s in skills if s.id == args.skill]
        if not chosen:
            known = ", ".join(s.id for s in skills) or "none"
            raise CommandError(f"no skill {args.skill!r} (registered: {known})")
        skills = chosen
    rows = [_describe(skill, pool) for skill in skills]
    if args.json:
        for row in rows:
            print(json.dumps(row))
    elif sys.stdout.isatty():
        _table(rows)
    else:
        _plain(rows)
    return EXIT_OK


def _fields(pool: descriptor_pool.DescriptorPool, full_name: str) -> list[str]:
    """'name: type' for each field of a message (empty for Empty; the type itself for WKTs)."""
    try:
        message = pool.FindMessageTypeByName(full_name)
    except KeyError:
        return [f"({full_name}: descriptor not published)"]
    if full_name in _JSON_TYPES:
        return [_JSON_TYPES[full_name]]
    return [f"{field.name}: {_type_name(field)}" for field in message.fields]


def _type_name(field: descriptor.FieldDescriptor) -> str:
    if field.message_type is not None:
        if field.message_type.GetOptions().map_entry:
            key, value = field.message_type.fields
            return f"map<{_type_name(key)}, {_type_name(value)}>"
        name = field.message_type.full_name
    elif field.enum_type is not None:
        name = field.enum_type.full_name
    else:
        name = _SCALARS.get(field.type, str(field.type))
    repeated = field.is_repeated
    return f"repeated {name}" if repeated else name


_JSON_TYPES = {
    "google.protobuf.ListValue": "(a JSON list)",
    "google.protobuf.Struct": "(a JSON object)",
    "google.protobuf.Value": "(any JSON value)",
}
_SCALARS = {
    getattr(descriptor.FieldDescriptor, f"TYPE_{n.upper()}"): n
    for n in [
        "double",
        "float",
        "int64",
        "uint64",
        "int32",
        "fixed64",
        "fixed32",
        "bool",
        "string",
        "bytes",
        "uint32",
        "sfixed32",
        "sfixed64",
        "sint32",
        "sint64",
    ]
}


def _describe(skill: skill_pb2.Skill, pool: descriptor_pool.DescriptorPool) -> dict[str, object]:
    row: dict[str, object] = {
        "id": skill.id,
        "description": skill.description,
        "parameter_type": skill.parameter_type,
        "parameters": _fields(pool, skill.parameter_type),
        "return_type": skill.return_type,
        "returns": _fields(pool, skill.return_type),
        "server": skill.server_address,
    }
    if skill.HasField("default_parameters"):
        defaults = any_to_json(skill.default_parameters, pool)
        if defaults:
            row["defaults"] = defaults
    return row


def _plain(rows: list[dict[str, object]]) -> None:
    for row in rows:
        print(f"{row['id']}  ({row['server']})")
        if row["description"]:
            print(f"  {row['description']}")
        for label, type_key, fields_key in (
            ("parameters", "parameter_type", "parameters"),
            ("returns", "return_type", "returns"),
        ):
            fields = row[fields_key]
            assert isinstance(fields, list)
            shown = ", ".join(fields) if fields else "(none)"
            print(f"  {label}: {row[type_key]} {{{shown}}}")
        if "defaults" in row:
            print(f"  defaults: {json.dumps(row['defaults'])}")


def _table(rows: list[dict[str, object]]) -> None:
    table = Table(title=f"{len(rows)} skills", show_lines=True)
    table.add_column("skill", style="bold cyan", no_wrap=True)
    table.add_column("parameters")
    table.add_column("returns")
    table.add_column("description", style="bright_black")
    for row in rows:
        params, returns = row["parameters"], row["returns"]
        assert isinstance(params, list) and isinstance(returns, list)
        table.add_row(
            str(row["id"]),
            f"[bright_black]{row['parameter_type']}[/]\n" + "\n".join(params),
            f"[bright_black]{row['return_type']}[/]\n" + "\n".join(returns),
            str(row["description"]),
        )
    Console().print(table)

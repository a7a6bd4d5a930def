"""`btexec skills`: the skill catalog, with each skill's parameter and return fields, and
the skill servers with their state; `btexec skills register ADDRESS` adds a skill server
while the executive runs.

Fields come from the message descriptors the skill servers publish, so the
catalog is exactly what a Task's parameters and a CEL expression can use. A server's
state (SERVING, or UNAVAILABLE since when and why) says whether Tasks can call its skills
now: a Task calling a skill of an UNAVAILABLE server fails at once.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import UTC, datetime

from btexec.client.cli._common import (
    CALL_TIMEOUT,
    EXIT_OK,
    CommandError,
    add_command,
    any_to_json,
    connected,
)
from btexec.client.tree_files import descriptor_pool_for
from btexec.v1 import skill_pb2
from btexec.v1.enums import short_name
from google.protobuf import descriptor, descriptor_pool
from rich.console import Console
from rich.table import Table


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = add_command(sub, "skills", "list the skills and their fields", __doc__ or "", handle)
    parser.add_argument(
        "skill",
        nargs="?",
        metavar="SKILL",
        help="show only this skill; `register ADDRESS` registers the skill server at ADDRESS",
    )
    parser.add_argument(
        "server", nargs="?", metavar="ADDRESS", help="with register: the skill server's HOST:PORT"
    )
    parser.add_argument(
        "--timeout",
        type=float,
        default=None,
        metavar="SECONDS",
        help="with register: how long the executive waits for the server to describe its "
        "skills (more than 0, at most 60; default: the executive's --skill-register-timeout)",
    )
    parser.add_argument("--json", action="store_true", help="one JSON object per skill")
    parser.add_argument(
        "--servers",
        action="store_true",
        help="list the skill servers and their state instead (with --json: one object each)",
    )


def handle(args: argparse.Namespace) -> int:
    if args.skill == "register":
        return register_server(args)
    if args.server is not None:
        raise CommandError(
            f"unexpected {args.server!r}: `btexec skills SKILL` shows one skill, "
            "`btexec skills register ADDRESS` registers a skill server"
        )
    with connected(args.address) as client:
        response = client.skills.ListSkills(skill_pb2.ListSkillsRequest(), timeout=CALL_TIMEOUT)
    skills = list(response.skills)
    servers = {server.address: _server_row(server) for server in response.servers}
    if args.skill:
        chosen = [s for s in skills if s.id == args.skill]
        if not chosen:
            known = ", ".join(s.id for s in skills) or "none"
            raise CommandError(f"no skill {args.skill!r} (registered: {known})")
        skills = chosen
        servers = {a: row for a, row in servers.items() if a == chosen[0].server_address}
    if args.servers:
        _print_servers(list(servers.values()), args.json)
        return EXIT_OK
    pool = descriptor_pool_for(s.file_descriptor_set for s in skills)
    rows = [_describe(skill, pool, servers.get(skill.server_address)) for skill in skills]
    if args.json:
        for row in rows:
            print(json.dumps(row))
    elif sys.stdout.isatty():
        _table(rows)
        _server_table(list(servers.values()))
    else:
        _plain(rows)
        _plain_servers(list(servers.values()))
    return EXIT_OK


def register_server(args: argparse.Namespace) -> int:
    """`btexec skills register ADDRESS`: RegisterSkillServer at run time, as --skill-server
    does at start-up; prints the server and the skills found (one JSON object with --json).
    The executive's refusals (a bad address, a server that does not answer, a skill id
    another server has) come back as one line, as every command's do."""
    if not args.server:
        raise CommandError("register needs the skill server's ADDRESS (HOST:PORT)")
    request = skill_pb2.RegisterSkillServerRequest(address=args.server)
    if args.timeout is not None:
        if not 0 < args.timeout <= 60:
            raise CommandError(
                f"--timeout must be more than 0 and at most 60, got {args.timeout:g}"
            )
        request.timeout.FromNanoseconds(int(args.timeout * 1e9))
    with connected(args.address) as client:
        wait = (args.timeout or 0) + CALL_TIMEOUT  # the executive's wait, then its answer
        response = client.skills.RegisterSkillServer(request, timeout=wait)
    row = _server_row(response.server)
    ids = [skill.id for skill in response.skills]
    if args.json:
        print(json.dumps({**row, "skills": ids}))
    else:
        print(f"registered {row['address']} ({row['state']}): {len(ids)} skills: {', '.join(ids)}")
    return EXIT_OK


def _server_row(server: skill_pb2.SkillServer) -> dict[str, object]:
    """A server's state for people and scripts: since is ISO 8601 UTC, age in seconds."""
    since_ns = server.since.ToNanoseconds()
    row: dict[str, object] = {
        "address": server.address,
        "state": short_name(skill_pb2.SkillServerState, server.state),
        "since": datetime.fromtimestamp(since_ns / 1e9, UTC).isoformat(timespec="seconds"),
        "for_seconds": round(max(time.time_ns() - since_ns, 0) / 1e9, 1),
        "skills": list(server.skill_ids),
    }
    if server.last_error:
        row["last_error"] = server.last_error
    if server.skill_set_change:
        row["skill_set_change"] = server.skill_set_change
    return row


def _server_line(row: dict[str, object]) -> str:
    line = f"{row['address']}  {row['state']} since {row['since']} ({row['for_seconds']} s)"
    if row["state"] != "SERVING" and "last_error" in row:
        line += f": {row['last_error']}"
    if "skill_set_change" in row:
        line += f"; skill set changed: {row['skill_set_change']}"
    return line


def _print_servers(rows: list[dict[str, object]], as_json: bool) -> None:
    for row in rows:
        print(json.dumps(row) if as_json else _server_line(row))


def _plain_servers(rows: list[dict[str, object]]) -> None:
    if rows:
        print("skill servers:")
        for row in rows:
            print(f"  {_server_line(row)}")


def _server_table(rows: list[dict[str, object]]) -> None:
    if not rows:
        return
    table = Table(title=f"{len(rows)} skill servers")
    for column in ("server", "state", "since", "last error"):
        table.add_column(column, no_wrap=column != "last error")
    for row in rows:
        colour = "green" if row["state"] == "SERVING" else "red"
        notes = [str(row.get("last_error", "")) if row["state"] != "SERVING" else ""]
        if "skill_set_change" in row:
            notes.append(f"skill set changed: {row['skill_set_change']}")
        table.add_row(
            str(row["address"]),
            f"[{colour}]{row['state']}[/]",
            f"{row['since']} ({row['for_seconds']} s)",
            "\n".join(note for note in notes if note),
        )
    Console().print(table)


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


def _describe(
    skill: skill_pb2.Skill,
    pool: descriptor_pool.DescriptorPool,
    server: dict[str, object] | None,
) -> dict[str, object]:
    row: dict[str, object] = {
        "id": skill.id,
        "description": skill.description,
        "parameter_type": skill.parameter_type,
        "parameters": _fields(pool, skill.parameter_type),
        "return_type": skill.return_type,
        "returns": _fields(pool, skill.return_type),
        "server": skill.server_address,
    }
    if server is not None:
        row["server_state"] = server["state"]
        row["server_since"] = server["since"]
    if skill.error_codes:
        row["errors"] = [
            {"code": e.code, "name": e.name, "description": e.description}
            for e in skill.error_codes
        ]
    if skill.resources:  # the equipment it holds for its whole call (docs/resources.md)
        row["resources"] = [
            {"slot": r.name, "type": r.type, "shared": r.shared, "description": r.description}
            for r in skill.resources
        ]
    if skill.HasField("default_parameters"):
        defaults = any_to_json(skill.default_parameters, pool)
        if defaults:
            row["defaults"] = defaults
    return row


def _plain(rows: list[dict[str, object]]) -> None:
    for row in rows:
        state = f", {row['server_state']}" if "server_state" in row else ""
        print(f"{row['id']}  ({row['server']}{state})")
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
        errors, slots = row.get("errors", []), row.get("resources", [])
        assert isinstance(errors, list) and isinstance(slots, list)  # as _row built them
        for error in errors:
            print(f"  error {error['code']} {error['name']}: {error['description']}")
        for slot in slots:
            shared = " (shared)" if slot["shared"] else ""
            print(f"  resource {slot['slot']}: {slot['type']}{shared} {slot['description']}")


def _table(rows: list[dict[str, object]]) -> None:
    table = Table(title=f"{len(rows)} skills", show_lines=True)
    table.add_column("skill", style="bold cyan", no_wrap=True)
    table.add_column("server", no_wrap=True)
    table.add_column("parameters")
    table.add_column("returns")
    table.add_column("description", style="bright_black")
    for row in rows:
        params, returns = row["parameters"], row["returns"]
        assert isinstance(params, list) and isinstance(returns, list)
        state = row.get("server_state", "")
        colour = "green" if state == "SERVING" else "red"
        table.add_row(
            str(row["id"]),
            f"{row['server']}\n[{colour}]{state}[/]",
            f"[bright_black]{row['parameter_type']}[/]\n" + "\n".join(params),
            f"[bright_black]{row['return_type']}[/]\n" + "\n".join(returns),
            str(row["description"]) + _errors_cell(row) + _resources_cell(row),
        )
    Console().print(table)


def _errors_cell(row: dict[str, object]) -> str:
    """The declared error codes under the description (what a recovery can match)."""
    errors = row.get("errors")
    if not isinstance(errors, list):
        return ""
    return "".join(f"\n[yellow]{e['code']} {e['name']}[/]" for e in errors)


def _resources_cell(row: dict[str, object]) -> str:
    """The resource slots it reserves (what a Task binds)."""
    slots = row.get("resources")
    if not isinstance(slots, list):
        return ""
    return "".join(
        f"\n[magenta]uses {r['slot']}: {r['type']}{' (shared)' if r['shared'] else ''}[/]"
        for r in slots
    )

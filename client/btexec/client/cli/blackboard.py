"""`btexec blackboard OP [KEY]`: an operation's blackboard values, rendered as JSON.

Without KEY: an object of every key and its value. With KEY: that value; a key the
blackboard does not have is an error that lists the keys it has.
Values are shown as protobuf JSON of their message (field names as in the
.proto); the skills' types come from the executive's skill catalog.
"""

from __future__ import annotations

import argparse
import functools
import json
import sys

import grpc
from btexec.client.cli._common import (
    CALL_TIMEOUT,
    EXIT_OK,
    Client,
    add_command,
    any_to_json,
    connected,
    operation_name,
    refusal,
)
from btexec.v1 import blackboard_pb2 as bb
from rich.console import Console
from rich.json import JSON


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = add_command(
        sub, "blackboard", "show blackboard values", __doc__ or "", handle, operation=True
    )
    parser.add_argument("key", nargs="?", metavar="KEY", help="one key (default: all)")
    parser.add_argument("--types", action="store_true", help="show each value's type URL beside it")


def _all_values(client: Client, name: str) -> list[bb.BlackboardValue]:
    """Every page of ListValues (a page holds at most 1000 values or about 1 MiB)."""
    values: list[bb.BlackboardValue] = []
    token = ""
    while True:
        response = client.blackboard.ListValues(
            bb.ListValuesRequest(operation=name, include_values=True, page_token=token),
            timeout=CALL_TIMEOUT,
        )
        values += response.values
        token = response.next_page_token
        if not token:
            return values


SHOWN_KEYS = 20  # keys named after a missing one; the rest are counted


def _keys_there(client: Client, name: str) -> str:
    """What a missing key's error goes on with: the keys the blackboard has (sorted)."""
    keys: list[str] = []
    token = ""
    while True:
        response = client.blackboard.ListValues(
            bb.ListValuesRequest(operation=name, page_token=token), timeout=CALL_TIMEOUT
        )
        keys += [value.key for value in response.values]
        token = response.next_page_token
        if not token:
            break
    if not keys:
        return "the blackboard is empty"
    keys.sort()
    more = f" and {len(keys) - SHOWN_KEYS} more" if len(keys) > SHOWN_KEYS else ""
    return f"its keys: {', '.join(keys[:SHOWN_KEYS])}{more}"


def _not_found(client: Client, name: str, key: str | None, details: str) -> str:
    """NOT_FOUND's details; for a missing key (not a missing operation) with the keys there."""
    if key and not details.startswith("no operation"):
        return f"{details}; {_keys_there(client, name)}"
    return details


def handle(args: argparse.Namespace) -> int:
    name = operation_name(args.operation)
    with connected(args.address) as client:
        not_found = functools.partial(_not_found, client, name, args.key)
        with refusal(grpc.StatusCode.NOT_FOUND, say=not_found):
            if args.key:
                value = client.blackboard.GetValue(
                    bb.GetValueRequest(operation=name, key=args.key), timeout=CALL_TIMEOUT
                )
                values = [value]
            else:
                values = _all_values(client, name)
        pool = client.pool()
    rendered: dict[str, object] = {}
    for value in values:
        data = any_to_json(value.value, pool)
        rendered[value.key] = {"type": value.type_url, "value": data} if args.types else data
    output: object = rendered[args.key] if args.key else rendered
    text = json.dumps(output, indent=2)
    if sys.stdout.isatty():
        Console().print(JSON(text))
    else:
        print(text)
    return EXIT_OK

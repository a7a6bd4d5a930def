"""`btexec trees`: the registered trees (TreeRegistry), which Tasks call by id like skills.

    btexec trees [list]            every registered tree: id, parameters, results, calls
    btexec trees show ID           one tree: its signature, then the tree as JSON
    btexec trees register FILE     register (or replace) the tree in a .json/.txtpb file
                                   (--id ID to register it under another id)
    btexec trees delete ID         remove it (trees calling it can no longer be used)

With --json, list and show print one JSON object per tree. See docs/trees.md.
"""

from __future__ import annotations

import argparse
import json
from datetime import UTC, datetime

from btexec.client.cli._common import (
    CALL_TIMEOUT,
    EXIT_OK,
    Client,
    CommandError,
    add_command,
    connected,
    load_tree_file,
)
from btexec.v1 import behavior_tree_pb2 as bt_pb2
from btexec.v1 import tree_registry_pb2 as tr
from btexec.v1 import tree_registry_pb2_grpc as tr_grpc
from google.protobuf import json_format

ACTIONS = ("list", "show", "register", "delete")


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = add_command(
        sub, "trees", "list, show, register or delete registered trees", __doc__ or "", handle
    )
    parser.add_argument("action", nargs="?", default="list", choices=ACTIONS, help="default: list")
    parser.add_argument("target", nargs="?", metavar="ID|FILE", help="a tree id, or a tree file")
    parser.add_argument("--id", dest="tree_id", help="register: the id to register it under")
    parser.add_argument("--json", action="store_true", help="list/show: one JSON object per tree")


def handle(args: argparse.Namespace) -> int:
    if args.action in ("show", "register", "delete") and not args.target:
        what = "FILE" if args.action == "register" else "ID"
        raise CommandError(f"trees {args.action} needs {what}")
    with connected(args.address) as client:
        stub = tr_grpc.TreeRegistryStub(client.channel)
        if args.action == "register":
            tree = load_tree_file(args.target, client)
            if args.tree_id:
                tree.tree_id = args.tree_id
            registered = stub.RegisterTree(tr.RegisterTreeRequest(tree=tree), timeout=CALL_TIMEOUT)
            print(f"registered {_line(registered)}")
        elif args.action == "delete":
            stub.DeleteTree(tr.DeleteTreeRequest(id=args.target), timeout=CALL_TIMEOUT)
            print(f"deleted tree {args.target}")
        elif args.action == "show":
            shown = stub.GetTree(tr.GetTreeRequest(id=args.target), timeout=CALL_TIMEOUT)
            _show(shown, args.json, client)
        else:
            trees = stub.ListTrees(tr.ListTreesRequest(), timeout=CALL_TIMEOUT).trees
            for registered in trees:
                print(json.dumps(_row(registered)) if args.json else _line(registered))
            if not trees and not args.json:
                print("no registered trees (btexec trees register FILE)")
    return EXIT_OK


def _fields(fields: list[bt_pb2.TreeField]) -> str:
    return ", ".join(f"{f.name}: {f.type}{'[]' if f.repeated else ''}" for f in fields)


def _row(registered: tr.RegisteredTree) -> dict[str, object]:
    signature = registered.tree.signature
    when = datetime.fromtimestamp(registered.register_time.ToNanoseconds() / 1e9, UTC)
    return {
        "id": registered.tree.tree_id,
        "name": registered.tree.name,
        "description": registered.skill.description,
        "parameter_type": registered.skill.parameter_type,
        "parameters": [json_format.MessageToDict(f) for f in signature.parameters],
        "return_type": registered.skill.return_type,
        "results": [json_format.MessageToDict(f) for f in signature.results],
        "return_value_expression": signature.return_value_expression,
        "calls": list(registered.calls),
        "registered": when.isoformat(timespec="seconds"),
    }


def _line(registered: tr.RegisteredTree) -> str:
    signature = registered.tree.signature
    text = f"{registered.tree.tree_id}({_fields(list(signature.parameters))})"
    if signature.results:
        text += f" -> ({_fields(list(signature.results))})"
    if registered.calls:
        text += f"  calls {', '.join(registered.calls)}"
    return text


def _show(registered: tr.RegisteredTree, as_json: bool, client: Client) -> None:
    """The tree's JSON needs the skills' types for its Tasks' parameters."""
    row = _row(registered)
    pool = client.pool()
    if as_json:
        row["tree"] = json_format.MessageToDict(registered.tree, descriptor_pool=pool)
        print(json.dumps(row))
        return
    print(_line(registered))
    print(f"  {row['description']}")
    print(f"  parameters: {row['parameter_type']}; result: {row['return_type'] or 'none'}")
    if row["return_value_expression"]:
        print(f"  result = {row['return_value_expression']}")
    print(f"  registered {row['registered']}")
    print(json_format.MessageToJson(registered.tree.root, indent=2, descriptor_pool=pool))

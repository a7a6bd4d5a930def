"""`btexec events OP`: an operation's node-state events, one line each.

Without --follow: the events so far of its current (or last) execution. With
--follow: then every new one, until the execution ends. --after N starts after
sequence number N; --json prints each event as protobuf JSON.
"""

from __future__ import annotations

import argparse

import grpc
from btexec.server.commands._common import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_UNREACHABLE,
    Client,
    CommandError,
    add_command,
    metadata,
    operation_name,
)
from btexec.server.commands._view import event_line
from btexec.v1 import executive_pb2 as ex
from google.protobuf import json_format


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    parser = add_command(sub, "events", "show an operation's events", __doc__ or "", handle)
    parser.add_argument("operation", metavar="OP", help="operation id (operations/ID or ID)")
    parser.add_argument(
        "-f", "--follow", action="store_true", help="keep printing new events until it ends"
    )
    parser.add_argument("--after", type=int, default=0, metavar="N", help="after sequence N")
    parser.add_argument("--json", action="store_true", help="protobuf JSON, one event a line")


def handle(args: argparse.Namespace) -> int:
    name = operation_name(args.operation)
    if args.after < 0:
        raise CommandError(f"--after must be >= 0, got {args.after}")
    client = Client.connect(args.address)
    try:
        try:
            meta = metadata(client.get_operation(name))
        except grpc.RpcError as error:
            if error.code() == grpc.StatusCode.NOT_FOUND:
                raise CommandError(str(error.details()), EXIT_UNREACHABLE) from None
            raise
        last = meta.last_sequence
        if not args.follow and last <= args.after:
            return EXIT_OK
        call = client.executive.WatchOperation(
            ex.WatchOperationRequest(name=name, after_sequence=args.after)
        )
        try:
            for event in call:
                if args.json:
                    text = json_format.MessageToJson(
                        event, preserving_proto_field_name=True, indent=None
                    )
                    print(text, flush=True)
                else:
                    print(event_line(event, meta.behavior_tree.tree_id), flush=True)
                if not args.follow and event.sequence >= last:
                    call.cancel()
                    break
        except KeyboardInterrupt:
            call.cancel()
            return EXIT_INTERRUPTED
        except grpc.RpcError as error:
            if error.code() != grpc.StatusCode.CANCELLED:
                raise
    finally:
        client.close()
    return EXIT_OK

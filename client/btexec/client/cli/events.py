"""`btexec events OP`: an operation's events (state changes, blackboard writes), one a line.

Without --follow: the events so far of its current (or last) execution. With
--follow: then every new one, until the execution ends. --after N starts after
sequence number N; --json prints each event as protobuf JSON.
"""

from __future__ import annotations

import argparse
import base64
import json

import grpc
from btexec.client.cli._common import (
    EXIT_INTERRUPTED,
    EXIT_OK,
    Client,
    CommandError,
    add_command,
    connected,
    metadata,
    operation_name,
    refusal,
)
from btexec.client.progress import event_line
from btexec.v1 import executive_pb2 as ex
from google.protobuf import descriptor_pool, json_format


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = add_command(
        sub, "events", "show an operation's events", __doc__ or "", handle, operation=True
    )
    parser.add_argument(
        "-f", "--follow", action="store_true", help="keep printing new events until it ends"
    )
    parser.add_argument("--after", type=int, default=0, metavar="N", help="after sequence N")
    parser.add_argument("--json", action="store_true", help="protobuf JSON, one event a line")


def handle(args: argparse.Namespace) -> int:
    name = operation_name(args.operation)
    if args.after < 0:
        raise CommandError(f"--after must be >= 0, got {args.after}")
    with connected(args.address) as client:
        with refusal(grpc.StatusCode.NOT_FOUND):
            meta = metadata(client.get_operation(name))
        last = meta.last_sequence
        if not args.follow and last <= args.after:
            return EXIT_OK
        call = client.watching.events(name, args.after)
        pool: descriptor_pool.DescriptorPool | None = None
        try:
            for event in call:
                if event.HasField("blackboard") and pool is None:
                    pool = _skill_messages(client)
                if args.json:
                    print(event_json(event, pool), flush=True)
                else:
                    print(event_line(event, meta.behavior_tree.tree_id, pool), flush=True)
                if not args.follow and event.sequence >= last:
                    call.cancel()
                    break
        except KeyboardInterrupt:
            call.cancel()
            return EXIT_INTERRUPTED
        except grpc.RpcError as error:
            if error.code() != grpc.StatusCode.CANCELLED:
                raise
    return EXIT_OK


def _skill_messages(client: Client) -> descriptor_pool.DescriptorPool:
    """The skills' messages, to show written values as JSON (the default pool if the
    registry cannot be read: values then show their type and size)."""
    try:
        return client.pool()
    except (grpc.RpcError, CommandError, ValueError):
        return descriptor_pool.Default()


def event_json(event: ex.NodeStateEvent, pool: descriptor_pool.DescriptorPool | None = None) -> str:
    """Protobuf JSON of an event; a written value of a type neither `pool` nor the default
    pool knows shows as {"@type": ..., "base64": ...} (protobuf JSON cannot name it)."""
    for where in (pool, None):
        try:
            return json_format.MessageToJson(
                event, preserving_proto_field_name=True, indent=None, descriptor_pool=where
            )
        except TypeError:  # an Any of an unknown type
            continue
    plain = ex.NodeStateEvent()
    plain.CopyFrom(event)
    value = plain.blackboard.value
    unknown = {"@type": value.type_url, "base64": base64.b64encode(value.value).decode()}
    plain.blackboard.ClearField("value")
    item = json_format.MessageToDict(plain, preserving_proto_field_name=True)
    item["blackboard"]["value"] = unknown
    return json.dumps(item)

"""What every client subcommand shares: the address and credential options, stubs, errors
as one line.

Each command's handler is wrapped by ``handles_errors`` so that bad input, an
unreachable executive or a refused request print one line on stderr
(``btexec NAME: ...``) and return a non-zero exit status; never a traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import os
import re
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import NoReturn

import grpc
from btexec.client.credentials import (
    CA_ENV,
    CERT_ENV,
    KEY_ENV,
    TOKEN_ENV,
    Credentials,
    CredentialsError,
)
from btexec.client.tree_files import (
    TreeFileError,
    UnknownTypeError,
    descriptor_pool_for,
    load_tree,
)
from btexec.client.watching import Watching
from btexec.v1 import (
    behavior_tree_pb2,
    blackboard_pb2_grpc,
    executive_pb2,
    executive_pb2_grpc,
    skill_pb2,
    skill_pb2_grpc,
)
from btexec.v1.enums import short_name
from google.longrunning import operations_pb2
from google.protobuf import any_pb2, descriptor_pool, json_format, message_factory
from google.protobuf.message import DecodeError, Message

DEFAULT_ADDRESS = "127.0.0.1:50051"
ADDRESS_ENV = "BTEXEC_ADDRESS"
# How long a unary call may take; enough for a loaded executive, short enough for a person.
CALL_TIMEOUT = 10.0

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
EXIT_UNREACHABLE = 3
EXIT_INTERRUPTED = 130

EXIT_STATUS_HELP = (
    "exit status: 0 success, 1 the operation failed or was cancelled, 2 bad input, "
    "3 the executive cannot be reached or refused the request, 130 interrupted"
)

Handler = Callable[[argparse.Namespace], int]


class CommandError(Exception):
    """An error for the person at the terminal: one line, and the exit status to return."""

    def __init__(self, message: str, status: int = EXIT_USAGE) -> None:
        super().__init__(message)
        self.status = status


def add_command(
    sub: argparse._SubParsersAction[argparse.ArgumentParser],
    name: str,
    help_text: str,
    description: str,
    handler: Handler,
    *,
    operation: bool = False,
) -> argparse.ArgumentParser:
    """Adds subcommand `name` with the --address option, errors as one line, and `handler`;
    with `operation`, its first argument is OP, an operation id with or without the
    operations/ prefix (operation_name reads it)."""
    parser: argparse.ArgumentParser = sub.add_parser(
        name,
        help=help_text,
        description=description,
        epilog=EXIT_STATUS_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--address",
        "--executive",
        dest="address",
        default=os.environ.get(ADDRESS_ENV, DEFAULT_ADDRESS),
        metavar="HOST:PORT",
        help=f"the executive (env {ADDRESS_ENV}; default %(default)s)",
    )
    add_credential_flags(parser)

    def one_line_error(message: str) -> NoReturn:
        print(f"btexec {name}: {message} (see btexec {name} --help)", file=sys.stderr)
        sys.exit(EXIT_USAGE)

    parser.error = one_line_error  # type: ignore[method-assign]  # one line, not usage
    parser.set_defaults(handler=handles_errors(name, handler))
    if operation:
        parser.add_argument("operation", metavar="OP", help="operation id (operations/ID or ID)")
    return parser


def add_credential_flags(parser: argparse.ArgumentParser) -> None:
    """--token, --ca-cert, --client-cert, --client-key; the environment fills what is not
    given, at use (so --help never shows a token)."""
    group = parser.add_argument_group("credentials")
    group.add_argument(
        "--token", default=None, help=f"bearer token for the executive (env {TOKEN_ENV})"
    )
    group.add_argument(
        "--ca-cert",
        default=None,
        metavar="PEM",
        help=f"dial over TLS trusting this CA (env {CA_ENV})",
    )
    group.add_argument(
        "--client-cert", default=None, metavar="PEM", help=f"client certificate (env {CERT_ENV})"
    )
    group.add_argument(
        "--client-key", default=None, metavar="PEM", help=f"its private key (env {KEY_ENV})"
    )


# The credentials of the command being run (set by handles_errors from its flags).
_credentials = Credentials()


def credentials_from(args: argparse.Namespace) -> Credentials:
    """The flags' credentials, the environment filling those not given."""
    return Credentials.from_env(
        getattr(args, "token", None),
        getattr(args, "ca_cert", None),
        getattr(args, "client_cert", None),
        getattr(args, "client_key", None),
    )


def open_channel(address: str, credentials: Credentials | None = None) -> grpc.Channel:
    """A channel to the executive with the command's credentials (CommandError if bad)."""
    if not address or ":" not in address:
        raise CommandError(f"--address must be HOST:PORT, got {address!r}")
    try:
        return (credentials or _credentials).channel(address)
    except CredentialsError as error:
        raise CommandError(str(error)) from None


def handles_errors(name: str, handler: Handler) -> Handler:
    """`handler` with every expected failure turned into one stderr line and an exit status."""

    @functools.wraps(handler)
    def run(args: argparse.Namespace) -> int:
        global _credentials
        try:
            return _run(args)
        finally:  # the command's credentials are the command's: main() may run again
            _credentials = Credentials()

    def _run(args: argparse.Namespace) -> int:
        global _credentials
        try:
            _credentials = credentials_from(args)
            return handler(args)
        except CommandError as error:
            status, message = error.status, str(error)
        except TreeFileError as error:
            status, message = EXIT_USAGE, str(error)
        except grpc.RpcError as error:
            status, message = EXIT_UNREACHABLE, rpc_message(error, args.address)
        except KeyboardInterrupt:
            status, message = EXIT_INTERRUPTED, "interrupted"
        except BrokenPipeError:  # e.g. `btexec events OP | head`
            sys.stderr.close()
            return EXIT_OK
        print(f"btexec {name}: {message}", file=sys.stderr)
        return status

    return run


def rpc_message(error: grpc.RpcError, address: str) -> str:
    """A failed call as a sentence naming the executive and what it said."""
    code = error.code() if hasattr(error, "code") else None
    details = (error.details() if hasattr(error, "details") else None) or str(error)
    details = " ".join(str(details).split())
    if code == grpc.StatusCode.UNAVAILABLE and _NOT_CONNECTED.match(details):
        return unreachable(address, details)
    if code == grpc.StatusCode.UNAVAILABLE:
        return f"the executive at {address} is unavailable: {details}"
    if code == grpc.StatusCode.DEADLINE_EXCEEDED:
        return f"the executive at {address} did not answer in time: {details}"
    if code == grpc.StatusCode.UNAUTHENTICATED:
        details += f" (pass --token or set {TOKEN_ENV})"
    name = code.name if code is not None else "error"
    return f"the executive at {address} refused the request: {name}: {details}"


# How gRPC's own details start when no connection could be made, as opposed to an executive
# that answered UNAVAILABLE itself ("the record cannot be read", "skill server ... is
# unreachable: ... failed to connect ...": a match at the start only).
_NOT_CONNECTED = re.compile(
    r"(failed to connect|connection refused|dns resolution|name resolution|socket closed|"
    r"connection reset|empty address list|no route to host|handshake)",
    re.IGNORECASE,
)


def unreachable(address: str, details: str) -> str:
    """The first thing a newcomer without a running executive reads: what failed, and the
    two ways out (start one, or point at the one they have), then gRPC's own words."""
    return (
        f"cannot reach the executive at {address}: start one with `btexec serve`, or point "
        f"to yours with --address HOST:PORT or {ADDRESS_ENV} ({details})"
    )


def operation_name(text: str) -> str:
    """'operations/ID' for an id given with or without the prefix."""
    text = text.strip()
    if not text or text == "operations/":
        raise CommandError("an operation id is required (e.g. operations/3f9c...)")
    return text if text.startswith("operations/") else f"operations/{text}"


def node_state_name(value: int) -> str:
    return short_name(behavior_tree_pb2.NodeState, value)


def operation_state_name(value: int) -> str:
    return short_name(executive_pb2.OperationState, value)


def failure_reason_name(value: int) -> str:
    return short_name(behavior_tree_pb2.FailureReason, value)


@dataclass
class Client:
    """Stubs for one executive, sharing one channel, and how it follows events (`watching`:
    batches or per-event, learnt once: btexec.client.watching)."""

    address: str
    channel: grpc.Channel
    executive: executive_pb2_grpc.ExecutiveServiceStub
    blackboard: blackboard_pb2_grpc.BlackboardServiceStub
    skills: skill_pb2_grpc.SkillRegistryStub
    watching: Watching
    _pool: descriptor_pool.DescriptorPool | None = None
    _skills: list[skill_pb2.Skill] | None = None

    @classmethod
    def connect(cls, address: str, credentials: Credentials | None = None) -> Client:
        """Stubs on one channel; `credentials` default to the running command's flags."""
        channel = open_channel(address, credentials)
        executive = executive_pb2_grpc.ExecutiveServiceStub(channel)
        return cls(
            address,
            channel,
            executive,
            blackboard_pb2_grpc.BlackboardServiceStub(channel),
            skill_pb2_grpc.SkillRegistryStub(channel),
            Watching(executive),
        )

    def close(self) -> None:
        self.channel.close()

    def list_skills(self) -> list[skill_pb2.Skill]:
        """The registry's skills, asked for once per client."""
        if self._skills is None:
            request = skill_pb2.ListSkillsRequest()
            self._skills = list(self.skills.ListSkills(request, timeout=CALL_TIMEOUT).skills)
        return self._skills

    def list_trees(self) -> list[skill_pb2.Skill]:
        """The registered trees as skills (their parameter and result messages); none from
        an executive without a TreeRegistry."""
        from btexec.v1 import tree_registry_pb2, tree_registry_pb2_grpc

        stub = tree_registry_pb2_grpc.TreeRegistryStub(self.channel)
        try:
            listed = stub.ListTrees(tree_registry_pb2.ListTreesRequest(), timeout=CALL_TIMEOUT)
        except grpc.RpcError as error:
            if error.code() == grpc.StatusCode.UNIMPLEMENTED:
                return []
            raise
        return [tree.skill for tree in listed.trees]

    def pool(self) -> descriptor_pool.DescriptorPool:
        """The skills' message types (parameters, results), fetched once from the registry."""
        if self._pool is None:
            sets = [s.file_descriptor_set for s in [*self.list_skills(), *self.list_trees()]]
            self._pool = descriptor_pool_for(sets)
        return self._pool

    def get_operation(self, name: str) -> operations_pb2.Operation:
        request = executive_pb2.GetOperationRequest(name=name)
        result: operations_pb2.Operation = self.executive.GetOperation(
            request, timeout=CALL_TIMEOUT
        )
        return result


def connected(address: str) -> contextlib.closing[Client]:
    """`with connected(args.address) as client:` what every command does with the executive:
    stubs on one channel, closed at the end whatever happens."""
    return contextlib.closing(Client.connect(address))


@contextlib.contextmanager
def refusal(
    *codes: grpc.StatusCode,
    say: Callable[[str], str] = str,
    status: int = EXIT_UNREACHABLE,
) -> Iterator[None]:
    """The executive's answer with one of `codes` (NOT_FOUND, say) becomes the command's own
    one line, worded by `say` from gRPC's details; every other failure goes on to
    handles_errors, which words it as a failed call."""
    try:
        yield
    except grpc.RpcError as error:
        if error.code() not in codes:
            raise
        raise CommandError(say(str(error.details())), status) from None


def create_operation(client: Client, path: str) -> str:
    """CreateOperation for the tree in `path` (the name of the new operation); a tree the
    executive refuses (INVALID_ARGUMENT) is bad input naming the file."""
    tree = load_tree_file(path, client)
    with refusal(
        grpc.StatusCode.INVALID_ARGUMENT,
        say=lambda details: f"{path}: the executive refused the tree: {details}",
        status=EXIT_USAGE,
    ):
        created = client.executive.CreateOperation(
            executive_pb2.CreateOperationRequest(behavior_tree=tree), timeout=CALL_TIMEOUT
        )
    name: str = created.name
    return name


def load_tree_file(path: str, client: Client | None) -> behavior_tree_pb2.BehaviorTree:
    """The tree in `path`; the skills' types come from the executive when the file needs them.

    The file is parsed first without the executive, so a malformed file is reported as such
    even when no executive is running.
    """
    try:
        return load_tree(path)
    except UnknownTypeError as first:
        if client is None:
            raise
        try:
            pool = client.pool()
        except grpc.RpcError as error:
            # What to do comes first: the file's types are only missing for want of it.
            unknown = re.search(r"unknown message type (?:\S*/)?([\w.]+)", str(first))
            what = f" ({unknown.group(1)})" if unknown else ""
            raise CommandError(
                f"{rpc_message(error, client.address)}; {path} needs the skills' message "
                f"types{what} from it",
                EXIT_UNREACHABLE,
            ) from None
        return load_tree(path, pool)


def metadata(operation: operations_pb2.Operation) -> executive_pb2.RunMetadata:
    """The RunMetadata of an operation (empty if it carries none)."""
    meta = executive_pb2.RunMetadata()
    if operation.HasField("metadata"):
        operation.metadata.Unpack(meta)
    return meta


def node_failure(operation: operations_pb2.Operation) -> executive_pb2.NodeFailure | None:
    """The NodeFailure in a failed operation's error details, if any."""
    for detail in operation.error.details:
        if detail.Is(executive_pb2.NodeFailure.DESCRIPTOR):
            failure = executive_pb2.NodeFailure()
            detail.Unpack(failure)
            return failure
    return None


def unpack_any(value: any_pb2.Any, pool: descriptor_pool.DescriptorPool | None) -> Message | None:
    """The message in `value`, from `pool` or the default pool; None if neither knows it."""
    full_name = value.type_url.rsplit("/", 1)[-1]
    for candidate in (pool, descriptor_pool.Default()):
        if candidate is None:
            continue
        try:
            descriptor = candidate.FindMessageTypeByName(full_name)
        except KeyError:
            continue
        message = message_factory.GetMessageClass(descriptor)()
        try:
            message.ParseFromString(value.value)
        except DecodeError:
            return None
        return message
    return None


def any_to_json(value: any_pb2.Any, pool: descriptor_pool.DescriptorPool | None) -> object:
    """An Any as JSON data: the unpacked message as protobuf JSON (proto field names).

    A type neither pool knows is shown as its type URL and size rather than failing.
    """
    message = unpack_any(value, pool)
    if message is None:
        return {"@type": value.type_url, "@unknown_type_bytes": len(value.value)}
    data: object = json_format.MessageToDict(message, preserving_proto_field_name=True)
    return data

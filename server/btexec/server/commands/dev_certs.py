"""`btexec dev-certs DIR`: a local CA, certificates and tokens for development and tests.

Writes DIR/ca.pem (and ca.key), server.pem/server.key (SANs localhost, 127.0.0.1, ::1 and
each --host), client.pem/client.key (subject CN=btexec-executive, O=btexec development:
the executive's identity towards skill servers) and DIR/tokens, one token per role
(viewer, operator, admin) stored as SHA-256 hashes. The tokens themselves are printed
once, here, and written nowhere: keep them.

  btexec dev-certs var/dev
  btexec serve --tls-cert var/dev/server.pem --tls-key var/dev/server.key \\
      --tokens var/dev/tokens
  BTEXEC_CA_CERT=var/dev/ca.pem BTEXEC_TOKEN=... btexec ops
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import NoReturn


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser: argparse.ArgumentParser = sub.add_parser(
        "dev-certs",
        help="write a development CA, certificates and tokens",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("directory", metavar="DIR", help="where to write (created if needed)")
    parser.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="NAME",
        help="another name or address for server.pem, e.g. a compose service (repeatable)",
    )
    parser.add_argument("--force", action="store_true", help="replace the files already there")

    def one_line_error(message: str) -> NoReturn:
        print(f"btexec dev-certs: {message} (see btexec dev-certs --help)", file=sys.stderr)
        sys.exit(2)

    parser.error = one_line_error  # type: ignore[method-assign]  # one line, not usage
    parser.set_defaults(handler=handle)


def handle(args: argparse.Namespace) -> int:
    # The CA (cryptography) is needed only when the command runs: imported at module load it
    # cost every `btexec` invocation, `--help` included, its import time (entry points load
    # each command's register).
    from btexec.server.security.dev_ca import SERVICE_FILES, DevCertsError, write_kit

    try:
        issued = write_kit(Path(args.directory), args.host, force=args.force)
    except DevCertsError as error:
        print(f"btexec dev-certs: {error}", file=sys.stderr)
        return 2
    where = issued.directory
    print(
        "wrote ca.pem, server.pem/.key, client.pem/.key, tokens and the service tokens "
        f"({', '.join(SERVICE_FILES)}) to {where}"
    )
    print("tokens (shown once; the file keeps only their SHA-256):")
    for role, (principal, token) in issued.tokens.items():
        print(f"  {role:<8} {principal:<13} {token}")
    return 0

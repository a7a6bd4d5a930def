"""The `btexec` operator CLI: one module per subcommand, with ``register(sub)``.

It ships with the client distribution, so `pip install btexec-client` alone gives
`btexec ops` (and every command here) against a remote executive. btexec.client.cli.main
discovers every module here that has ``register``; modules whose names start with an
underscore are shared helpers. These commands are clients of a running executive: they
speak only the gRPC API (never the interpreter), so they behave exactly like any remote
client. The server's subcommands (`serve`, `web`, `dev-certs`, and `ops --db`) come from
the btexec-server distribution through the ``btexec.commands`` entry points (main.py).

Exit status, for every command: 0 success, 1 the operation failed or was
cancelled, 2 bad input (arguments, tree file), 3 the executive cannot be
reached or refused the request, 130 interrupted (Ctrl-C).
"""

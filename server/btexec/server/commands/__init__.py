"""The btexec subcommands other than `serve`: one module each, with ``register(sub)``.

btexec.server.cli discovers every module here that has ``register``; modules
whose names start with an underscore are shared helpers. These commands are
clients of a running executive: they speak only the gRPC API (never the
interpreter), so they behave exactly like any remote client.

Exit status, for every command: 0 success, 1 the operation failed or was
cancelled, 2 bad input (arguments, tree file), 3 the executive cannot be
reached or refused the request, 130 interrupted (Ctrl-C).
"""

"""The btexec subcommands that need the server's modules: `web`, `dev-certs`, `ops --db`.

The CLI itself is the client's (btexec.client.cli); these modules join it through the
``btexec.commands`` and ``btexec.ops_db`` entry points in server/pyproject.toml, so a
client-only install lists them and says what to install instead of failing on an import.
"""

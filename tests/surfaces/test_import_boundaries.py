"""The distributions' boundaries hold: each imports only what its pyproject.toml depends on.

btexec ships five distributions from one tree (protos/ btexec-api, client/ btexec-client,
skills_sdk/ btexec-skills, world/ btexec-world, server/ btexec-server). An import across a
boundary that the dependencies do not declare works in this checkout and breaks an install of
that distribution alone (`pip install btexec-client` must not need the executive or PyBullet,
and gives the whole operator CLI, btexec.client.cli). Inside the server, only its parts of the
CLI (`cli.py`'s `serve` and `commands/`: `web`, `dev-certs`, `ops --db`, which the client's CLI
finds through entry points, never by import) and the web view, clients of an executive over
gRPC, may use the client library: the interpreter, the services and the store must not depend
on it. Every import counts, inside functions and under TYPE_CHECKING too, since
each one ties the two packages together. An ast walk, no import-linter: the rules are few.
"""

from __future__ import annotations

import ast
import tomllib
from collections.abc import Iterator
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

# Distribution folder -> (its name, the btexec packages it ships).
DISTRIBUTIONS = {
    "protos": ("btexec-api", ("btexec.v1", "btexec.examples")),
    "client": ("btexec-client", ("btexec.client",)),
    "skills_sdk": ("btexec-skills", ("btexec.skills",)),
    "world": ("btexec-world", ("btexec.world",)),
    "server": ("btexec-server", ("btexec.server",)),
}
# Server modules that are parts of the client's CLI or clients of an executive, and may use
# btexec.client.
SERVER_OPERATOR_TOOLS = ("btexec.server.cli", "btexec.server.commands", "btexec.server.web")


def within(module: str, packages: tuple[str, ...]) -> bool:
    return any(module == package or module.startswith(package + ".") for package in packages)


def imported(source: str) -> Iterator[tuple[int, str]]:
    """(line, module) for every absolute btexec import in ``source``."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.lineno, node.module
            if node.module == "btexec":  # from btexec import server
                for alias in node.names:
                    yield node.lineno, f"btexec.{alias.name}"


def module_name(folder: str, path: Path) -> str:
    parts = path.relative_to(ROOT / folder).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def allowed_packages(folder: str) -> tuple[str, ...]:
    """The btexec packages of the distribution in ``folder`` and of its declared dependencies."""
    project = tomllib.loads((ROOT / folder / "pyproject.toml").read_text())["project"]
    names = {dependency.split()[0].split("[")[0] for dependency in project["dependencies"]}
    names.add(project["name"])
    return tuple(
        package
        for name, packages in DISTRIBUTIONS.values()
        if name in names
        for package in packages
    )


def violations(folder: str, module: str, source: str) -> list[str]:
    allowed = allowed_packages(folder)
    everything = tuple(p for _, packages in DISTRIBUTIONS.values() for p in packages)
    found = []
    for line, target in imported(source):
        if not within(target, everything):
            continue  # not one of ours (or the bare "btexec" namespace)
        if not within(target, allowed):
            found.append(f"{module}:{line} imports {target}, not a dependency of {folder}/")
        elif (
            within(module, ("btexec.server",))
            and within(target, ("btexec.client",))
            and not within(module, SERVER_OPERATOR_TOOLS)
        ):
            found.append(f"{module}:{line} imports {target}: only the operator tools may")
    return found


def sources(folder: str) -> Iterator[tuple[str, str]]:
    for path in sorted((ROOT / folder / "btexec").rglob("*.py")):
        if not path.name.endswith(("_pb2.py", "_pb2_grpc.py")):
            yield module_name(folder, path), path.read_text()


def test_every_distribution_imports_only_its_declared_dependencies() -> None:
    problems = [
        problem
        for folder in DISTRIBUTIONS
        for module, source in sources(folder)
        for problem in violations(folder, module, source)
    ]
    assert problems == []


def test_the_rules_that_matter_most_follow_from_the_dependencies() -> None:
    """The client, the skills SDK and the world do not depend on the server (so the check above
    keeps them apart); were a pyproject.toml to gain such a dependency, this says so."""
    for folder in ("client", "skills_sdk", "world"):
        assert not within("btexec.server", allowed_packages(folder)), folder
    assert not within("btexec.world", allowed_packages("client"))


def test_the_check_reports_each_kind_of_leak() -> None:
    leak = "from btexec.server.events import EventLog\n"
    assert violations("client", "btexec.client.x", leak) == [
        "btexec.client.x:1 imports btexec.server.events, not a dependency of client/"
    ]
    assert violations("skills_sdk", "btexec.skills.x", "def f():\n    import btexec.server\n")
    assert violations("world", "btexec.world.x", "from btexec import server\n")
    interpreter = "from btexec.client.blackboard_value import X\n"
    assert violations("server", "btexec.server.cel.parsing", interpreter) == [
        "btexec.server.cel.parsing:1 imports btexec.client.blackboard_value: "
        "only the operator tools may"
    ]
    assert violations("server", "btexec.server.commands.web", interpreter) == []
    assert violations("server", "btexec.server.cli", interpreter) == []
    assert violations("client", "btexec.client.cli.ops", "from btexec.server import cli\n")
    assert violations("client", "btexec.client.x", "from btexec.v1 import skill_pb2\n") == []


def test_the_cli_is_the_clients_and_the_server_only_adds_to_it() -> None:
    """The `btexec` script is btexec-client's; btexec-server declares its subcommands as entry
    points naming modules it ships (so a client-only install never imports them)."""
    client = tomllib.loads((ROOT / "client" / "pyproject.toml").read_text())["project"]
    server = tomllib.loads((ROOT / "server" / "pyproject.toml").read_text())["project"]
    assert client["scripts"] == {"btexec": "btexec.client.cli.main:main"}
    assert "scripts" not in server
    points = server["entry-points"]
    assert sorted(points["btexec.commands"]) == ["dev-certs", "serve", "web"]
    for value in [*points["btexec.commands"].values(), *points["btexec.ops_db"].values()]:
        module = value.split(":")[0]
        assert within(module, ("btexec.server",)), value
        path = ROOT / "server" / Path(*module.split("."))
        assert path.with_suffix(".py").is_file(), value

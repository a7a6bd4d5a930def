"""A robot cell and the fleet view of deploy/k8s, run as real processes from their own
manifests: each container's command, arguments and environment as written, each pod given
only the Secret files its volume projects (decoded from the Secret manifests that
`btexec dev-certs` + `generate.py secrets` made), against a real PostgreSQL set up by the
manifest's own init script. Only what a cluster would change is changed: service names
become the processes' loopback addresses, and 0.0.0.0 with a fixed port becomes loopback
with a free one (the health-only ports too: every pod's is 8081, all on one loopback here).

It shows the wiring holds: TLS everywhere and tokens where the manifests put them, the
executive reaching the robot skill server and the standalone world, the pick-and-place tree
succeeding, the cell's web view asking for a token, the fleet view showing the cell and its
operation with its link, and the fleet's PostgreSQL login reading but never writing.
"""

from __future__ import annotations

import base64
import json
import os
import re
import subprocess
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import grpc
import psycopg
import pytest
from btexec.client.credentials import Credentials
from btexec.v1 import executive_pb2, executive_pb2_grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc

from tests.deploy.manifests import Fleet, Pod, manifest_files
from tests.support.postgres import PostgresServer, free_port, postgres_cluster
from tests.support.processes import BTEXEC, PYTHON, REPO, ServerProcess, started

pytestmark = pytest.mark.timeout(300)

CELL = "cell-a"
NS = f"btexec-{CELL}"
SECRETS_DIR = "/run/secrets/btexec"


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, str]]:
    """The cell's dev set, its role tokens (printed once), and the Secret manifests."""
    root = tmp_path_factory.mktemp("k8s")
    hosts = subprocess.run(
        [PYTHON, str(REPO / "deploy/k8s/generate.py"), "--print-hosts", CELL],
        capture_output=True, text=True, check=True,
    ).stdout.split()  # fmt: skip
    done = subprocess.run(
        [BTEXEC, "dev-certs", str(root / CELL), *hosts], capture_output=True, text=True, check=True
    )
    tokens = dict(re.findall(r"^\s+(\w+)\s+dev-\w+\s+(\S+)$", done.stdout, re.M))
    subprocess.run(
        [PYTHON, str(REPO / "deploy/k8s/generate.py"), "secrets", "--certs", str(root),
         "--cell", f"{CELL}:robot"],
        capture_output=True, text=True, check=True,
    )  # fmt: skip
    return root, tokens


@pytest.fixture(scope="module")
def manifests(certs: tuple[Path, dict[str, str]]) -> Fleet:
    root, _ = certs
    return Fleet.load([*manifest_files(REPO / "deploy/k8s"), *manifest_files(root / "secrets")])


def _secret_files(fleet: Fleet, pod: Pod, into: Path) -> Path:
    """The files the pod's projected volume holds, decoded from the Secret manifests."""
    data = {(s["metadata"]["namespace"], s["metadata"]["name"]): s["data"] for s in fleet.secrets}
    into.mkdir(parents=True)
    for volume in pod.spec["volumes"]:
        for source in volume.get("projected", {}).get("sources", []):
            secret = source["secret"]
            for item in secret["items"]:
                encoded = data[(pod.namespace, secret["name"])][item["key"]]
                (into / item["path"]).write_bytes(base64.b64decode(encoded))
    return into


def _process(
    fleet: Fleet, pod: Pod, folder: Path, rename: dict[str, str]
) -> tuple[list[str], dict[str, str]]:
    """The container's argv and environment, as the manifest says, renamed for loopback."""
    (container,) = pod.containers
    secrets = _secret_files(fleet, pod, folder)

    def local(value: str) -> str:
        value = value.replace(SECRETS_DIR, str(secrets))
        for old, new in rename.items():
            value = value.replace(old, new)
        return value

    command = container.get("command") or ["btexec"]  # the executive image's ENTRYPOINT
    program = {"btexec": BTEXEC, "python": PYTHON}[command[0]]
    argv = [program, *map(local, command[1:]), *map(local, container.get("args", []))]
    env = {
        v["name"]: local(str(v["value"])) for v in container["env"] if "value" in v
    }  # PGPASSWORD (a secretKeyRef) is not needed: the test cluster trusts loopback
    for name in [n for n in env if n.endswith("_HEALTH_PORT")]:
        env[name] = str(free_port())
    return argv, env


@pytest.fixture(scope="module")
def database() -> Iterator[tuple[PostgresServer, str]]:
    with postgres_cluster() as server:
        yield server, server.create_database()


def _init_script(fleet: Fleet, server: PostgresServer, url: str, folder: Path) -> None:
    """deploy/k8s/fleet/postgres.yaml's init script, run by psql as the image would."""
    (config,) = [d for _, d in fleet.docs if d["kind"] == "ConfigMap"]
    script = config["data"]["10-fleet-role.sh"]
    folder.mkdir()
    (folder / "fleet-password").write_text("unused-under-trust")
    script = script.replace("/run/secrets/postgres", str(folder))
    env = dict(
        os.environ,
        PATH=f"{server.bindir}:{os.environ['PATH']}",
        POSTGRES_USER="btexec",
        POSTGRES_DB=url.rsplit("/", 1)[1],
        PGHOST="127.0.0.1",
        PGPORT=str(server.port),
    )
    done = subprocess.run(["sh", "-c", script], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


@pytest.fixture(scope="module")
def envs() -> dict[str, dict[str, str]]:
    """Each process's environment as started (filled by `cell`), for its probes."""
    return {}


@pytest.fixture(scope="module")
def cell(
    manifests: Fleet,
    database: tuple[PostgresServer, str],
    envs: dict[str, dict[str, str]],
    tmp_path_factory: pytest.TempPathFactory,
) -> Iterator[dict[str, ServerProcess]]:
    server, url = database
    folder = tmp_path_factory.mktemp("pods")
    _init_script(manifests, server, url, folder / "postgres")
    db = {
        "postgresql://btexec@postgres.btexec.svc:5432/btexec": url,
        "postgresql://btexec_fleet@postgres.btexec.svc:5432/btexec": url.replace(
            "btexec@", "btexec_fleet@"
        ),
    }
    free = "127.0.0.1:0"

    def run(namespace: str, name: str, rename: dict[str, str]) -> Any:
        argv, env = _process(manifests, manifests.pod(namespace, name), folder / name, rename)
        envs[name] = env
        return started(argv, env=env, ready_timeout=90)

    port = free_port()
    executive_at = f"127.0.0.1:{port}"
    with (
        run(NS, "world", {"0.0.0.0:50054": free}) as world,
        run(NS, "skills-robot", {"0.0.0.0:50053": free}) as robot,
    ):
        renames = {
            "0.0.0.0:50051": executive_at,
            f"executive.{NS}:50051": executive_at,
            "world:50054": world.address,
            "skills-robot:50053": robot.address,
            **db,
        }
        with (
            run(NS, "executive", renames) as executive,
            run(NS, "web", {"0.0.0.0:8080": free, "executive:50051": executive.address}) as web,
            run("btexec", "fleet-web", {"0.0.0.0:8080": free, **db}) as fleet_web,
        ):
            yield {
                "world": world,
                "robot": robot,
                "executive": executive,
                "web": web,
                "fleet-web": fleet_web,
            }


def _tls(certs: Path) -> grpc.ChannelCredentials:
    return grpc.ssl_channel_credentials((certs / CELL / "ca.pem").read_bytes())


def test_every_server_answers_health_over_tls_only(
    cell: dict[str, ServerProcess], certs: tuple[Path, dict[str, str]]
) -> None:
    root, _ = certs
    for name in ("world", "robot", "executive"):
        with grpc.secure_channel(cell[name].address, _tls(root)) as channel:
            answer = health_pb2_grpc.HealthStub(channel).Check(
                health_pb2.HealthCheckRequest(), timeout=30
            )
            assert answer.status == health_pb2.HealthCheckResponse.SERVING, name
        with grpc.insecure_channel(cell[name].address) as plain, pytest.raises(grpc.RpcError):
            health_pb2_grpc.HealthStub(plain).Check(health_pb2.HealthCheckRequest(), timeout=5)


def test_the_native_probes_pass_in_plaintext_without_certificates(
    cell: dict[str, ServerProcess], manifests: Fleet, envs: dict[str, dict[str, str]]
) -> None:
    """What the kubelet's `grpc:` probe does: a plaintext grpc.health.v1 Check of the whole
    server (no service name), no certificate, no token, at the port the probe names (the
    server's health port; here renamed to the free one its environment was given)."""
    for name, server in (("executive", "executive"), ("skills-robot", "robot"), ("world", "world")):
        (container,) = manifests.pod(NS, name).containers
        probes = {container[k]["grpc"]["port"] for k in ("startupProbe", "readinessProbe",
                                                          "livenessProbe")}  # fmt: skip
        (variable,) = [v for v in container["env"] if v["name"].endswith("_HEALTH_PORT")]
        assert probes == {int(variable["value"])}, name
        address = f"127.0.0.1:{envs[name][variable['name']]}"
        assert any(address in line for line in cell[server].output), cell[server].output
        with grpc.insecure_channel(address) as plain:
            answer = health_pb2_grpc.HealthStub(plain).Check(
                health_pb2.HealthCheckRequest(), timeout=30
            )
            assert answer.status == health_pb2.HealthCheckResponse.SERVING, name
            # ...and nothing else there: the executive's API is on its TLS port only.
            with pytest.raises(grpc.RpcError) as refused:
                executive_pb2_grpc.ExecutiveServiceStub(plain).ListOperations(
                    executive_pb2.ListOperationsRequest(), timeout=30
                )
            assert refused.value.code() == grpc.StatusCode.UNIMPLEMENTED, name


def test_the_cell_runs_pick_and_place_with_tokens(
    cell: dict[str, ServerProcess], certs: tuple[Path, dict[str, str]]
) -> None:
    root, tokens = certs
    executive = cell["executive"].address
    with grpc.secure_channel(executive, _tls(root)) as channel:
        stub = executive_pb2_grpc.ExecutiveServiceStub(channel)
        with pytest.raises(grpc.RpcError) as refused:
            stub.ListOperations(executive_pb2.ListOperationsRequest(), timeout=30)
        assert refused.value.code() == grpc.StatusCode.UNAUTHENTICATED
    env = dict(os.environ, BTEXEC_CA_CERT=str(root / CELL / "ca.pem"))
    # The walk of docs/deploy.md: register the pick tree (admin), run the cell's cycle
    # (operator), which calls it for each object.
    for token, argv in (
        ("admin", ["trees", "register", "examples/trees/pick.json"]),
        ("operator", ["run", "--plain", "examples/trees/pick_cell.json"]),
    ):
        done = subprocess.run(
            [BTEXEC, argv[0], "--address", executive, *argv[1:-1], str(REPO / argv[-1])],
            env=dict(env, BTEXEC_TOKEN=tokens[token]),
            capture_output=True, text=True, timeout=240,
        )  # fmt: skip
        assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-2000:]
    assert "SUCCEEDED" in done.stdout
    credentials = Credentials(token=tokens["viewer"], ca_cert=root / CELL / "ca.pem")
    with credentials.channel(executive) as channel:
        listing = executive_pb2_grpc.ExecutiveServiceStub(channel).ListOperations(
            executive_pb2.ListOperationsRequest(), timeout=30
        )
    assert len(listing.operations) == 1


def test_the_exec_probes_pass_against_the_running_cell(
    cell: dict[str, ServerProcess], envs: dict[str, dict[str, str]], tmp_path: Path
) -> None:
    """`generate.py --probes exec` (clusters without gRPC probe TLS): each probe command, in
    its container's environment, says SERVING over TLS; pointed at a closed port, it fails."""
    done = subprocess.run(
        [PYTHON, str(REPO / "deploy/k8s/generate.py"), "--probes", "exec", "--out",
         str(tmp_path), "--cell", f"{CELL}:robot"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    variant = Fleet.load(manifest_files(tmp_path))
    closed = f"127.0.0.1:{free_port()}"
    for name, server in (("executive", "executive"), ("skills-robot", "robot"), ("world", "world")):
        command = variant.pod(NS, name).containers[0]["livenessProbe"]["exec"]["command"]
        for address, ok in ((cell[server].address, True), (closed, False)):
            env = dict(envs[name], BTEXEC_ADDRESS=address, SKILL_SERVER_PORT=address.split(":")[1])
            argv = [{"btexec": BTEXEC, "python": PYTHON}[command[0]], *command[1:]]
            argv = [a.replace("127.0.0.1:50054", address) for a in argv]
            probe = subprocess.run(argv, env=dict(os.environ, **env), capture_output=True,
                                   text=True, timeout=60)  # fmt: skip
            assert (probe.returncode == 0) == ok, (name, address, probe.stdout + probe.stderr)
            if ok:
                assert "SERVING" in probe.stdout, name


def _get(url: str) -> Any:
    with urllib.request.urlopen(url, timeout=30) as answer:
        return json.load(answer)


ENABLE = {
    "name": "enable",
    "root": {"id": 1, "name": "enable", "task": {"call_behavior": {
        "skill_id": "enable_motion",
        "parameters": {"@type": "type.googleapis.com/btexec.examples.v1.MotionEnableParams"},
    }}},
}  # fmt: skip


def test_the_web_views_and_the_fleet_role(
    cell: dict[str, ServerProcess],
    database: tuple[PostgresServer, str],
    certs: tuple[Path, dict[str, str]],
    tmp_path: Path,
) -> None:
    root, tokens = certs
    tree = tmp_path / "enable.json"
    tree.write_text(json.dumps(ENABLE))
    done = subprocess.run(
        [BTEXEC, "run", "--plain", "--address", cell["executive"].address, str(tree)],
        env=dict(os.environ, BTEXEC_CA_CERT=str(root / CELL / "ca.pem"),
                 BTEXEC_TOKEN=tokens["operator"]),
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    # The cell's web view is a client of a token-checking executive over TLS.
    assert _get(f"{cell['web'].address}/api/session") == {"signed_in": False, "needs_token": True}
    # The fleet view: the cell, healthy at the address it announced, and its operations
    # linking to the cell's host.
    fleet = _get(f"{cell['fleet-web'].address}/api/fleet")
    (row,) = fleet["cells"]
    assert (row["name"], row["health"], row["connected"]) == (CELL, "SERVING", True)
    assert row["address"] == cell["executive"].address
    ids = [op["id"] for op in fleet["operations"]]
    assert ids
    for op in fleet["operations"]:
        assert op["url"] == f"https://{CELL}.btexec.example/operations/{op['id']}"
    # `btexec ops --db` with the fleet's login lists the cell's operation (docs/deploy.md).
    _, url = database
    fleet_url = url.replace("btexec@", "btexec_fleet@")
    done = subprocess.run(
        [BTEXEC, "ops", "--db", fleet_url, "--json"], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    assert all(ident in done.stdout for ident in ids)
    # The fleet's login reads everything and writes nothing.
    with psycopg.connect(fleet_url, autocommit=True) as conn:
        assert conn.execute("SELECT count(*) FROM btexec.cells").fetchone() == (1,)
        with pytest.raises(psycopg.errors.InsufficientPrivilege):
            conn.execute("DELETE FROM btexec.operations")

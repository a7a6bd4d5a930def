"""deploy/k8s: the committed manifests are the generator's output, valid for Kubernetes 1.37
(kubernetes-validate --strict), their probes check the ports the servers listen on, their
NetworkPolicies select real pods and let exactly the intended clients through, every
container is bounded and unprivileged, the images are the ones `make image` builds, and every
Secret file a pod mounts is one that `btexec dev-certs` + `generate.py secrets` provide.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest
import yaml  # type: ignore[import-untyped]
from cryptography import x509

from tests.deploy.manifests import (
    EXTERNAL_INGRESS,
    GENERATE,
    K8S,
    Fleet,
    Pod,
    manifest_files,
    validate,
)
from tests.support.processes import BTEXEC, PYTHON, REPO

CELLS = {"cell-a": "robot", "cell-b": "robot", "cell-c": "basic"}
SECRETS_DIR = "/run/secrets/btexec/"
GRPC_SERVERS = ("executive", "skills-robot", "skills-basic", "world")
PROBES = ("startupProbe", "readinessProbe", "livenessProbe")


@pytest.fixture(scope="module")
def fleet() -> Fleet:
    return Fleet.load(manifest_files())


def generate(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([PYTHON, str(GENERATE), *args], capture_output=True, text=True, cwd=REPO)


def test_committed_manifests_are_what_the_generator_writes(tmp_path: Path) -> None:
    done = generate("--check")
    assert done.returncode == 0, done.stderr
    # --check notices a hand edit and a stale file.
    assert generate("--out", str(tmp_path)).returncode == 0
    edited = tmp_path / "cells" / "cell-a" / "executive.yaml"
    edited.write_text(edited.read_text().replace("cpu: 250m", "cpu: 251m"))
    (tmp_path / "fleet" / "old.yaml").write_text("kind: Namespace\n")
    done = generate("--check", "--out", str(tmp_path))
    assert done.returncode == 1
    assert "cells/cell-a/executive.yaml" in done.stderr and "fleet/old.yaml" in done.stderr


def test_one_cell_and_three_cells_are_laid_out(fleet: Fleet) -> None:
    assert {n for n, ls in fleet.namespaces.items() if ls.get("btexec.io/role") == "cell"} == {
        f"btexec-{c}" for c in CELLS
    }
    for cell, kind in CELLS.items():
        names = {p.name for p in fleet.workloads() if p.namespace == f"btexec-{cell}"}
        expected = {"executive", "web"} | (
            {"skills-robot", "world"} if kind == "robot" else {"skills-basic"}
        )
        assert names == expected, cell
    assert {p.name for p in fleet.workloads() if p.namespace == "btexec"} == {
        "postgres",
        "fleet-web",
    }


def test_kubernetes_validate_strict_is_clean(fleet: Fleet) -> None:
    done = validate(manifest_files())
    assert done.returncode == 0, done.stdout + done.stderr
    assert len(fleet.docs) > 40


def test_kubernetes_validate_refuses_an_unknown_field(tmp_path: Path) -> None:
    """The check can fail: a misspelt field in a copy of a real manifest is an error."""
    text = (K8S / "cells" / "cell-a" / "executive.yaml").read_text()
    bad = tmp_path / "executive.yaml"
    bad.write_text(text.replace("readinessProbe:", "readinessProbes:", 1))
    done = validate([bad])
    assert done.returncode != 0
    assert "readinessProbes" in done.stdout + done.stderr


def test_other_variants_validate_too(tmp_path: Path) -> None:
    """Exec probes (the TLS port's own health check, no plaintext port), another prefix,
    five cells."""
    cells = [f"--cell=line-{i}:{'robot' if i % 2 else 'basic'}" for i in range(1, 6)]
    done = generate(
        "--out", str(tmp_path), "--probes", "exec", "--image-prefix", "registry.example/btexec",
        *cells,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    paths = manifest_files(tmp_path)
    assert len({p.parent for p in paths}) == 6
    done = validate(paths)
    assert done.returncode == 0, done.stdout + done.stderr
    variant = Fleet.load(paths)
    for pod in variant.workloads():
        for container in pod.containers:
            assert (
                container["image"].startswith("registry.example/btexec-") or pod.name == "postgres"
            )
            if "startupProbe" in container:
                assert "exec" in container["livenessProbe"], pod
                # No health port: nothing of this variant is plaintext.
                assert _health_port(container) is None, pod
                assert len(container["ports"]) == 1, pod
    for policy in variant.policies:
        for rule in policy["spec"].get("ingress") or []:
            assert "from" in rule, policy["metadata"]


def _health_port(container: dict[str, object]) -> int | None:
    """The port of the server's health-only listener: --health-port, else the
    *_HEALTH_PORT variable of its environment (BTEXEC_, BTEXEC_SKILLS_, BTEXEC_WORLD_)."""
    args = [str(a) for a in container.get("args", [])]  # type: ignore[attr-defined]
    if "--health-port" in args:
        return int(args[args.index("--health-port") + 1])
    for variable in container.get("env", []):  # type: ignore[attr-defined]
        if variable["name"].endswith("_HEALTH_PORT"):
            return int(variable["value"])
    return None


def _listen_port(container: dict[str, object]) -> int:
    """The port the server binds: its --listen argument, else BTEXEC_LISTEN."""
    args = [str(a) for a in container.get("args", [])]  # type: ignore[attr-defined]
    listen = args[args.index("--listen") + 1] if "--listen" in args else None
    for variable in container.get("env", []):  # type: ignore[attr-defined]
        if variable["name"] == "BTEXEC_LISTEN" and listen is None:
            listen = variable["value"]
    assert listen, f"{container['name']}: no --listen and no BTEXEC_LISTEN"
    host, _, port = listen.rpartition(":")
    assert host == "0.0.0.0", f"{container['name']} must listen on the pod's addresses"
    return int(port)


def test_probes_check_the_port_each_server_listens_on(fleet: Fleet) -> None:
    """gRPC servers: native probes of the whole server's grpc.health.v1 (no service name)
    on the plaintext health-only port the server is told to open (no alpha `mode: TLS`: the
    kubelet probes in plaintext); web views: HTTP on their port."""
    checked = 0
    for pod in fleet.workloads():
        for container in pod.containers:
            declared = {p["containerPort"] for p in container["ports"]}
            probes = [container[k] for k in PROBES if k in container]
            assert {"readinessProbe", "livenessProbe"} <= set(container), pod
            if pod.name == "postgres":
                continue
            port = _listen_port(container)
            health = _health_port(container)
            if pod.name in GRPC_SERVERS:
                assert health is not None and health != port, pod
                assert declared == {port, health}, pod
                assert len(probes) == 3, pod
            else:
                assert health is None and declared == {port}, pod
            for probe in probes:
                if "grpc" in probe:
                    assert probe["grpc"] == {"port": health}, pod
                else:
                    assert probe["httpGet"]["port"] == port, pod
                checked += 1
    assert checked >= 25


def test_probe_sources_narrow_the_health_port_rule(tmp_path: Path) -> None:
    """--probe-source CIDR: the health port admits only the nodes' addresses given; a bad
    CIDR, or one with exec probes, is one clear error."""
    done = generate("--out", str(tmp_path), "--cell", "cell-a:robot",
                    "--probe-source", "10.0.0.0/16", "--probe-source", "fd00::/64")  # fmt: skip
    assert done.returncode == 0, done.stderr
    paths = manifest_files(tmp_path)
    assert validate(paths).returncode == 0
    variant = Fleet.load(paths)
    for name in ("executive", "skills-robot", "world"):
        allowed = variant.allowed_sources(variant.pod("btexec-cell-a", name))
        assert allowed is not None
        assert allowed[8081] == {"ipBlock 10.0.0.0/16", "ipBlock fd00::/64"}, name
    bad = generate("--out", str(tmp_path), "--probe-source", "10.0.0.1/16")
    assert bad.returncode == 2 and "--probe-source: not a CIDR" in bad.stderr, bad.stderr
    both = generate("--out", str(tmp_path), "--probes", "exec", "--probe-source", "10.0.0.0/8")
    assert both.returncode == 2 and "--probe-source is for --probes grpc" in both.stderr


def test_services_reach_the_ports_pods_serve(fleet: Fleet) -> None:
    for svc in fleet.services:
        namespace = svc["metadata"]["namespace"]
        pods = fleet.selected(namespace, {"matchLabels": svc["spec"]["selector"]})
        assert len(pods) == 1, svc["metadata"]["name"]
        for port in svc["spec"]["ports"]:
            assert port["targetPort"] in pods[0].ports(), svc["metadata"]["name"]


def test_every_address_a_pod_dials_is_a_service(fleet: Fleet) -> None:
    """Skill servers, the world, the executive and PostgreSQL, as the clients name them."""
    services = {(s["metadata"]["name"], s["metadata"]["namespace"]) for s in fleet.services}
    ports = {
        (s["metadata"]["name"], s["metadata"]["namespace"]): {p["port"] for p in s["spec"]["ports"]}
        for s in fleet.services
    }
    dialed = 0
    for pod in fleet.workloads():
        for container in pod.containers:
            values = [str(a) for a in container.get("args", [])]
            values += [str(v.get("value", "")) for v in container.get("env", [])]
            for value in values:
                for match in re.finditer(r"(?:^|[/@,])([a-z][a-z0-9-.{}]*):(\d{4,5})", value):
                    host, port = match.group(1), int(match.group(2))
                    if host in ("0.0.0.0", "127.0.0.1"):
                        continue
                    name, _, namespace = host.partition(".")
                    namespace = namespace.split(".")[0] or pod.namespace
                    targets = [namespace] if "{cell}" not in namespace else [
                        n for n in fleet.namespaces if n.startswith("btexec-")
                    ]  # fmt: skip
                    for target in targets:
                        assert (name, target) in services, f"{pod} dials {host}:{port}"
                        assert port in ports[(name, target)], f"{pod} dials {host}:{port}"
                    dialed += 1
    assert dialed >= 10


def test_network_policy_selectors_match_real_pods(fleet: Fleet) -> None:
    assert fleet.policies
    for policy in fleet.policies:
        name = f"{policy['metadata']['namespace']}/{policy['metadata']['name']}"
        namespace = policy["metadata"]["namespace"]
        assert namespace in fleet.namespaces, name
        targets = fleet.selected(namespace, policy["spec"]["podSelector"])
        assert targets, f"{name} selects no pod"
        for rule in policy["spec"].get("ingress") or []:
            for peer in rule.get("from", []):
                assert fleet.peer_pods(namespace, peer), f"{name}: {peer} matches no pod"
            for port in rule["ports"]:
                assert all(port["port"] in t.ports() for t in targets), f"{name}: {port}"
    # Every namespace denies by default: a new pod is unreachable until a policy says who.
    for namespace in fleet.namespaces:
        if namespace == EXTERNAL_INGRESS.namespace:
            continue
        assert any(
            p["metadata"]["namespace"] == namespace and p["spec"]["podSelector"] == {}
            and not p["spec"].get("ingress")
            for p in fleet.policies
        ), namespace  # fmt: skip


def test_who_may_reach_whom(fleet: Fleet) -> None:
    """Only the executive reaches skill servers; only the web views (the cell's and the
    fleet's) and the ingress controller reach the executive; PostgreSQL only from executives
    and the fleet view; the world only from its cell's executive and robot skill server.
    The gRPC servers' health-only ports are open to any source (the kubelet's probes come
    from the node; without --probe-source the manifests cannot know its addresses), and no
    other port is."""

    executives = {str(p) for p in fleet.workloads() if p.name == "executive"}
    for pod in fleet.workloads():
        allowed = fleet.allowed_sources(pod)
        assert allowed is not None, f"{pod} is open to every pod"
        assert set(allowed) == pod.ports(), pod
        (health,) = [_health_port(c) for c in pod.containers]
        if pod.name in GRPC_SERVERS:
            assert health is not None and allowed.pop(health) is None, pod
        (sources,) = allowed.values()  # the one other port
        assert sources is not None, f"{pod} is open to every source"
        ns = pod.namespace
        if pod.name.startswith("skills-"):
            expected = {f"{ns}/executive"}
        elif pod.name == "world":
            expected = {f"{ns}/executive", f"{ns}/skills-robot"}
        elif pod.name == "executive":
            expected = {f"{ns}/web", "btexec/fleet-web", str(EXTERNAL_INGRESS)}
        elif pod.name == "postgres":
            expected = executives | {"btexec/fleet-web"}
        else:
            expected = {str(EXTERNAL_INGRESS)}
        assert sources == expected, pod


def test_every_container_is_bounded_and_unprivileged(fleet: Fleet) -> None:
    for pod in fleet.workloads():
        spec = pod.spec
        assert spec["automountServiceAccountToken"] is False, pod
        security = spec["securityContext"]
        assert security["runAsNonRoot"] is True and security["runAsUser"] > 0, pod
        assert security["seccompProfile"] == {"type": "RuntimeDefault"}, pod
        restricted = fleet.namespaces[pod.namespace]["pod-security.kubernetes.io/enforce"]
        assert restricted == "restricted", pod
        for container in pod.containers:
            for kind in ("requests", "limits"):
                assert set(container["resources"][kind]) == {"cpu", "memory"}, pod
            context = container["securityContext"]
            assert context["allowPrivilegeEscalation"] is False, pod
            assert context["capabilities"] == {"drop": ["ALL"]}, pod
            assert context["readOnlyRootFilesystem"] is True, pod
            mounted = {m["mountPath"] for m in container["volumeMounts"]}
            assert "/tmp" in mounted, pod


def test_images_are_the_ones_make_image_builds(fleet: Fleet) -> None:
    surfaces = (REPO / "mk" / "surfaces.mk").read_text()
    prefix = re.search(r"^IMAGE_PREFIX\s*\?=\s*(\S+)", surfaces, re.M)
    assert prefix
    built = {
        f"{prefix.group(1)}-{name}:latest"
        for name in re.findall(r"-t \$\(IMAGE_PREFIX\)-(\S+):latest", surfaces)
    }
    assert built == {"localhost/btexec-executive:latest", "localhost/btexec-skill-server:latest"}
    dockerfile = (REPO / "Dockerfile").read_text()
    uid = int(re.findall(r"^USER (\d+)", dockerfile, re.M)[0])
    for pod in fleet.workloads():
        if pod.name == "postgres":
            continue
        assert pod.spec["securityContext"]["runAsUser"] == uid, pod
        for container in pod.containers:
            assert container["image"] in built, pod
            # PyBullet (the world) and the CLI are only in the executive image.
            wants_executive = pod.name in ("executive", "world", "web", "fleet-web")
            assert container["image"].endswith(
                "-executive:latest" if wants_executive else "-skill-server:latest"
            ), pod
            for arg in container.get("command", []):
                if arg.startswith("examples/"):
                    assert (REPO / arg).is_file(), f"{pod}: no {arg} in the image"


def _mounted_files(pod: Pod) -> dict[str, tuple[str, str]]:
    """path under /run/secrets/btexec -> (Secret, key), from the projected volume."""
    found: dict[str, tuple[str, str]] = {}
    for volume in pod.spec["volumes"]:
        for source in volume.get("projected", {}).get("sources", []):
            secret = source["secret"]
            for item in secret["items"]:
                found[item["path"]] = (secret["name"], item["key"])
    return found


@pytest.fixture(scope="module")
def secrets(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Fleet]:
    """Real `btexec dev-certs` per cell, then `generate.py secrets`."""
    certs = tmp_path_factory.mktemp("certs")
    for cell in CELLS:
        hosts = generate("--print-hosts", cell)
        assert hosts.returncode == 0, hosts.stderr
        done = subprocess.run(
            [BTEXEC, "dev-certs", str(certs / cell), *hosts.stdout.split()],
            capture_output=True,
            text=True,
        )
        assert done.returncode == 0, done.stderr
    done = generate("secrets", "--certs", str(certs))
    assert done.returncode == 0, done.stderr
    return certs, Fleet.load(manifest_files(certs / "secrets"))


def test_generated_secrets_validate_and_hold_every_mounted_file(
    fleet: Fleet, secrets: tuple[Path, Fleet]
) -> None:
    certs, secret_fleet = secrets
    assert validate(manifest_files(certs / "secrets")).returncode == 0
    keys = {
        (s["metadata"]["namespace"], s["metadata"]["name"]): set(s["data"])
        for s in secret_fleet.secrets
    }
    used = 0
    for pod in fleet.workloads():
        files = _mounted_files(pod)
        for secret, key in files.values():
            assert key in keys[(pod.namespace, secret)], f"{pod}: {secret} has no {key}"
        for volume in pod.spec["volumes"]:
            if "secret" in volume:
                assert (pod.namespace, volume["secret"]["secretName"]) in keys, pod
        for container in pod.containers:
            for variable in container["env"]:
                value = str(variable.get("value", ""))
                if value.startswith(SECRETS_DIR):
                    assert value.removeprefix(SECRETS_DIR) in files, f"{pod}: {value}"
                    used += 1
                ref = variable.get("valueFrom", {}).get("secretKeyRef")
                if ref:
                    assert ref["key"] in keys[(pod.namespace, ref["name"])], pod
    assert used >= 20
    # The PostgreSQL password is one and the same wherever it is copied.
    passwords = {
        s["data"]["password"]
        for s in secret_fleet.secrets
        if s["metadata"]["name"] == "postgres-auth"
    }
    assert len(passwords) == 1
    # The secrets never leave var/: nothing under deploy/ holds a key.
    for path in manifest_files():
        assert "PRIVATE KEY" not in path.read_text(), path


def test_server_certificates_name_every_host_clients_dial(secrets: tuple[Path, Fleet]) -> None:
    certs, _ = secrets
    for cell, kind in CELLS.items():
        pem = (certs / cell / "server.pem").read_bytes()
        names = set(
            x509.load_pem_x509_certificate(pem)
            .extensions.get_extension_for_class(x509.SubjectAlternativeName)
            .value.get_values_for_type(x509.DNSName)
        )
        dialed = {"executive", f"executive.btexec-{cell}"}
        dialed |= {"skills-robot", "world"} if kind == "robot" else {"skills-basic"}
        assert dialed <= names, cell


def test_the_postgres_init_script_makes_a_read_only_fleet_role() -> None:
    docs = list(yaml.safe_load_all((K8S / "fleet" / "postgres.yaml").read_text()))
    config = next(d for d in docs if d and d["kind"] == "ConfigMap")
    script = config["data"]["10-fleet-role.sh"]
    assert "CREATE ROLE btexec_fleet LOGIN" in script and "pg_read_all_data" in script
    web = yaml.safe_load_all((K8S / "fleet" / "fleet-web.yaml").read_text())
    args = next(d for d in web if d["kind"] == "Deployment")["spec"]["template"]["spec"][
        "containers"
    ][0]["args"]
    assert args[args.index("--fleet-db") + 1].startswith("postgresql://btexec_fleet@")


def test_btexec_containers_arguments_and_environment_parse(
    fleet: Fleet, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Every `btexec serve` / `btexec web` container's args, with its environment, are
    accepted by the real command line (a misspelt flag or a bad value would exit 2)."""
    from btexec.server.cli import build_parser

    parsed = 0
    for pod in fleet.workloads():
        for container in pod.containers:
            args = [str(a) for a in container.get("args", [])]
            if container.get("command") or not args or args[0] not in ("serve", "web"):
                continue
            with monkeypatch.context() as env:
                for variable in container["env"]:
                    env.setenv(variable["name"], str(variable.get("value", "secret")))
                namespace = build_parser().parse_args(args)
            if args[0] == "serve":
                assert namespace.cell == pod.labels["btexec.io/cell"], pod
                assert namespace.db.startswith("postgresql://"), pod
                assert namespace.listen == "0.0.0.0:50051", pod
                assert namespace.health_port == 8081, pod
            else:
                assert namespace.listen == ("0.0.0.0", 8080), pod
            parsed += 1
    assert parsed == 2 * len(CELLS) + 1

"""The Dockerfile lints clean and agrees with compose.yaml (targets, health checks, volume,
TLS and tokens as secrets); compose's own environment runs real processes over TLS.

Building and running the images needs buildah and root: that is `make image-smoke`.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import yaml  # type: ignore[import-untyped]
from btexec.client import connect

from tests.support.processes import BTEXEC, PYTHON, REPO, started

DOCKERFILE = (REPO / "Dockerfile").read_text()
COMPOSE = yaml.safe_load((REPO / "compose.yaml").read_text())


def _stage(name: str) -> str:
    """The text of one build stage of the Dockerfile."""
    match = re.search(rf"^FROM \S+ AS {name}\n(.*?)(?=^FROM |\Z)", DOCKERFILE, re.S | re.M)
    assert match, f"no stage {name}"
    return match.group(1)


def test_hadolint_is_clean() -> None:
    done = subprocess.run(
        [str(REPO / ".venv" / "bin" / "hadolint"), "Dockerfile"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stdout + done.stderr


def test_both_targets_run_unprivileged_and_check_their_health() -> None:
    for target in ("executive", "skill-server"):
        stage = _stage(target)
        users = re.findall(r"^USER (\S+)$", stage, re.M)
        assert users and users[-1].split(":")[0] not in ("0", "root"), target
        assert re.search(r"^HEALTHCHECK .*CMD \[", stage, re.M), target
    assert "btexec_world" not in _stage("skill-server") and "pybullet" not in _stage("skill-server")
    assert 'CMD ["btexec", "health"]' in _stage("executive")
    assert 'CMD ["python", "-m", "btexec.skills.health"]' in _stage("skill-server")


def test_compose_wires_the_images_health_checks_and_the_database_volume() -> None:
    services = COMPOSE["services"]
    assert set(services) == {"executive", "skills-basic", "skills-robot", "web"}
    for name, service in services.items():
        assert service["healthcheck"]["test"][0] == "CMD", name
        if name.startswith("skills-"):
            assert service["healthcheck"]["test"] == ["CMD", "python", "-m", "btexec.skills.health"]
        assert f"AS {service['build']['target']}\n" in DOCKERFILE, name
    executive = services["executive"]
    assert executive["healthcheck"]["test"] == ["CMD", "btexec", "health"]
    assert "btexec-db:/var/lib/btexec" in executive["volumes"] and "btexec-db" in COMPOSE["volumes"]
    assert executive["environment"]["BTEXEC_DB"].startswith("/var/lib/btexec/")
    assert 'VOLUME ["/var/lib/btexec"]' in _stage("executive")
    for dependency in ("skills-basic", "skills-robot"):
        assert executive["depends_on"][dependency] == {"condition": "service_healthy"}
    servers = executive["environment"]["BTEXEC_SKILL_SERVERS"]
    assert "skills-basic:50052" in servers
    web = services["web"]
    assert web["command"][:1] == ["web"] and "executive:50051" in web["command"]
    assert web["depends_on"]["executive"] == {"condition": "service_healthy"}
    assert web["ports"] == ["127.0.0.1:8080:8080"]  # the host's loopback only
    assert "http://127.0.0.1:8080/" in web["healthcheck"]["test"][-1]


def test_no_plaintext_stopgap_and_secrets_never_in_the_images() -> None:
    for text in (DOCKERFILE, (REPO / "compose.yaml").read_text()):
        assert "--insecure" not in text and "INSECURE" not in text
    assert "var/" in (REPO / ".gitignore").read_text().split()
    # Only what the images build from goes into the context: no var/, no keys.
    ignore = (REPO / ".dockerignore").read_text().split()
    assert "*" in ignore and "!var/" not in ignore
    secrets = COMPOSE["secrets"]
    for name, secret in secrets.items():
        assert secret["file"].startswith("var/compose/"), name
    for name, service in COMPOSE["services"].items():
        mounted = set(service["secrets"])
        assert mounted <= set(secrets), name
        for key, value in service["environment"].items():
            if str(value).startswith("/run/secrets/"):
                assert value.removeprefix("/run/secrets/") in mounted, (name, key)
    executive = COMPOSE["services"]["executive"]["environment"]
    for key in ("BTEXEC_TLS_CERT", "BTEXEC_TLS_KEY", "BTEXEC_TOKENS", "BTEXEC_SKILL_TLS_CA"):
        assert executive[key].startswith("/run/secrets/"), key
    assert "ca.key" not in str(COMPOSE) and "client.key" not in str(COMPOSE)


def _compose_environment(service: str, kit: Path) -> dict[str, str]:
    """A service's compose environment with /run/secrets/NAME mapped to the kit's files."""
    files = {
        name: secret["file"].removeprefix("var/compose/")
        for name, secret in COMPOSE["secrets"].items()
    }
    environment: dict[str, str] = {}
    for key, value in COMPOSE["services"][service]["environment"].items():
        value = str(value)
        if value.startswith("/run/secrets/"):
            value = str(kit / files[value.removeprefix("/run/secrets/")])
        environment[key] = value
    return environment


def _command(service: str) -> list[str]:
    """The service's command, on a free loopback port and with the venv's python."""
    command = [
        PYTHON if part == "python" else part for part in COMPOSE["services"][service]["command"]
    ]
    listen = command.index("--listen") + 1
    command[listen] = "127.0.0.1:0"
    return [str(REPO / part) if part.startswith("examples/") else part for part in command]


def test_compose_environment_runs_tls_and_tokens_end_to_end(tmp_path: Path) -> None:
    """skills-robot and the executive with compose's environment (secrets from a real
    `btexec dev-certs`): the health probes pass over TLS and a robot Task runs."""
    kit = tmp_path / "compose"
    made = subprocess.run([BTEXEC, "dev-certs", str(kit)], capture_output=True, text=True)
    assert made.returncode == 0, made.stderr
    operator = next(
        line.split()[2] for line in made.stdout.splitlines() if line.split()[:1] == ["operator"]
    )
    robot_env = _compose_environment("skills-robot", kit)
    with started(_command("skills-robot"), env=robot_env) as robot:
        probe = subprocess.run(
            [PYTHON, "-m", "btexec.skills.health", "--address", robot.address],
            env={**os.environ, **robot_env},
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert probe.returncode == 0, probe.stdout + probe.stderr
        assert probe.stdout.strip() == f"{robot.address}: SERVING"
        plain = subprocess.run(
            [PYTHON, "-m", "btexec.skills.health", "--address", robot.address],
            env={k: v for k, v in os.environ.items() if not k.startswith("BTEXEC_")},
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert plain.returncode == 1, plain.stdout  # a plaintext probe fails against TLS
        env = _compose_environment("executive", kit)
        env.update(
            BTEXEC_LISTEN="127.0.0.1:0",
            BTEXEC_DB=":memory:",
            BTEXEC_SKILL_SERVERS=robot.address,
            BTEXEC_ADVERTISE="",
        )
        with started([BTEXEC, "serve"], env=env, ready_timeout=60) as executive:
            env["BTEXEC_ADDRESS"] = executive.address
            health = subprocess.run(
                [BTEXEC, "health"],
                env={**os.environ, **env},
                capture_output=True,
                text=True,
                timeout=30,
            )
            assert health.returncode == 0, health.stdout + health.stderr
            solution = connect(executive.address, token=operator, ca_cert=str(kit / "ca.pem"))
            solution.executive.run(solution.skills.dio_read_input(), timeout=60)

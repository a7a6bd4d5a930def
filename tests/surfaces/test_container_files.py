"""The Dockerfile lints clean and agrees with compose.yaml (targets, health checks, volume).

Building and running the images needs buildah and root: that is `make image-smoke`.
"""

from __future__ import annotations

import re
import subprocess

import yaml  # type: ignore[import-untyped]

from tests.support.processes import REPO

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


def test_compose_wires_the_images_health_checks_and_the_database_volume() -> None:
    services = COMPOSE["services"]
    assert set(services) == {"executive", "skills-basic", "skills-robot"}
    for name, service in services.items():
        assert service["healthcheck"]["test"][0] == "CMD", name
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

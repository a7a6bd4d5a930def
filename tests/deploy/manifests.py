"""The Kubernetes manifests under deploy/k8s as a small model the tests reason over: pods (a
workload's pod template, with its namespace and labels), namespaces, policies, services.

NetworkPolicy semantics modelled (the parts the manifests use): a pod selected by no policy
of type Ingress accepts everything; once selected, only what some selecting policy's `from`
peers allow. A peer with only a podSelector means pods of the policy's namespace; with a
namespaceSelector, pods in the namespaces it matches (every namespace carries its
`kubernetes.io/metadata.name` label, as the API server sets it); an ipBlock, the addresses
it names (the nodes', for the kubelet's probes); a rule without `from`, any source.
"""

from __future__ import annotations

import subprocess
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml  # type: ignore[import-untyped]

from tests.support.processes import REPO

K8S = REPO / "deploy" / "k8s"
GENERATE = K8S / "generate.py"
VALIDATE = str(REPO / ".venv" / "bin" / "kubernetes-validate")
KUBERNETES_VERSION = "1.37.0"
# The ingress controller is installed by the cluster's owner, not by these manifests.
INGRESS_NAMESPACE = "ingress-nginx"
INGRESS_POD = {"app.kubernetes.io/name": "ingress-nginx"}
WORKLOADS = ("Deployment", "StatefulSet", "DaemonSet")

Doc = dict[str, Any]


def documents(paths: Iterable[Path]) -> list[tuple[Path, Doc]]:
    found = []
    for path in paths:
        for doc in yaml.safe_load_all(path.read_text()):
            if doc:
                found.append((path, doc))
    return found


def manifest_files(root: Path = K8S) -> list[Path]:
    return sorted(root.rglob("*.yaml"))


def validate(paths: Iterable[Path]) -> subprocess.CompletedProcess[str]:
    """`kubernetes-validate --strict` (unknown fields are errors) at the pinned version."""
    return subprocess.run(
        [VALIDATE, "--strict", "--quiet", "-k", KUBERNETES_VERSION, *map(str, paths)],
        capture_output=True,
        text=True,
    )


@dataclass
class Pod:
    """A workload's pod template."""

    kind: str
    name: str
    namespace: str
    labels: dict[str, str]
    spec: Doc = field(compare=False)

    @property
    def containers(self) -> list[Doc]:
        return list(self.spec["containers"])

    def ports(self) -> set[int]:
        return {p["containerPort"] for c in self.containers for p in c.get("ports", [])}

    def __str__(self) -> str:
        return f"{self.namespace}/{self.name}"


EXTERNAL_INGRESS = Pod("external", "ingress-nginx", INGRESS_NAMESPACE, INGRESS_POD, {})


def matches(selector: Doc, the_labels: dict[str, str]) -> bool:
    """matchLabels and matchExpressions (In, NotIn, Exists, DoesNotExist)."""
    for key, value in (selector.get("matchLabels") or {}).items():
        if the_labels.get(key) != value:
            return False
    for expression in selector.get("matchExpressions") or []:
        key, op, values = expression["key"], expression["operator"], expression.get("values", [])
        present = key in the_labels
        if op == "In" and the_labels.get(key) not in values:
            return False
        if op == "NotIn" and present and the_labels[key] in values:
            return False
        if op == "Exists" and not present:
            return False
        if op == "DoesNotExist" and present:
            return False
    return True


class Fleet:
    """Every resource of a set of manifest files."""

    def __init__(self, docs: list[tuple[Path, Doc]]) -> None:
        self.docs = docs
        self.namespaces: dict[str, dict[str, str]] = {INGRESS_NAMESPACE: {}}
        self.pods: list[Pod] = [EXTERNAL_INGRESS]
        self.policies: list[Doc] = []
        self.services: list[Doc] = []
        self.secrets: list[Doc] = []
        for _, doc in docs:
            kind = doc["kind"]
            metadata = doc["metadata"]
            if kind == "Namespace":
                self.namespaces[metadata["name"]] = dict(metadata.get("labels") or {})
            elif kind in WORKLOADS:
                template = doc["spec"]["template"]
                self.pods.append(
                    Pod(
                        kind,
                        metadata["name"],
                        metadata["namespace"],
                        dict(template["metadata"]["labels"]),
                        template["spec"],
                    )
                )
            elif kind == "NetworkPolicy":
                self.policies.append(doc)
            elif kind == "Service":
                self.services.append(doc)
            elif kind == "Secret":
                self.secrets.append(doc)
        for name, the_labels in self.namespaces.items():
            the_labels.setdefault("kubernetes.io/metadata.name", name)

    @classmethod
    def load(cls, paths: Iterable[Path]) -> Fleet:
        return cls(documents(paths))

    def workloads(self) -> Iterator[Pod]:
        return (p for p in self.pods if p is not EXTERNAL_INGRESS)

    def pod(self, namespace: str, name: str) -> Pod:
        for pod in self.pods:
            if (pod.namespace, pod.name) == (namespace, name):
                return pod
        raise KeyError(f"{namespace}/{name}")

    def selected(self, namespace: str, selector: Doc) -> list[Pod]:
        return [p for p in self.pods if p.namespace == namespace and matches(selector, p.labels)]

    def peer_pods(self, policy_namespace: str, peer: Doc) -> list[Pod]:
        pod_selector = peer.get("podSelector", {})
        if "namespaceSelector" in peer:
            spaces = [
                n for n, ls in self.namespaces.items() if matches(peer["namespaceSelector"], ls)
            ]
        else:
            spaces = [policy_namespace]
        return [p for p in self.pods if p.namespace in spaces and matches(pod_selector, p.labels)]

    def allowed_sources(self, pod: Pod) -> dict[int, set[str] | None] | None:
        """By port: who (namespace/name, or "ipBlock CIDR") may open a connection to `pod`
        there; None for a port open to any source (a rule without `from`). None: anyone on
        every port (no policy selects it)."""
        selecting = [
            p
            for p in self.policies
            if p["metadata"]["namespace"] == pod.namespace
            and "Ingress" in p["spec"].get("policyTypes", ["Ingress"])
            and matches(p["spec"]["podSelector"], pod.labels)
        ]
        if not selecting:
            return None
        found: dict[int, set[str] | None] = {}
        for policy in selecting:
            for rule in policy["spec"].get("ingress") or []:
                sources: set[str] | None = None
                if "from" in rule:
                    sources = set()
                    for peer in rule["from"]:
                        if "ipBlock" in peer:
                            sources.add(f"ipBlock {peer['ipBlock']['cidr']}")
                        else:
                            sources.update(str(p) for p in self.peer_pods(pod.namespace, peer))
                for port in [p["port"] for p in rule.get("ports") or []]:
                    known = found.get(port, set())
                    found[port] = None if sources is None or known is None else known | sources
        return found

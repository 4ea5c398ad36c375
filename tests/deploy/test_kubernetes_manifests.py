"""The Kubernetes manifests under deploy/kubernetes/: their structure, checked without a cluster.

scripts/kube_smoke.py's manifest_problems holds the checks (the smoke test runs them too, before it
plays the Deployment); here the committed manifests must pass them, and each of a set of broken
copies must fail the check meant for it, so that a check that cannot fail is seen.
"""

from __future__ import annotations

import copy
import importlib.util
import shlex
from decimal import Decimal
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[2]
MANIFESTS = REPO / "deploy" / "kubernetes"


def _load_smoke():
    spec = importlib.util.spec_from_file_location("kube_smoke", REPO / "scripts" / "kube_smoke.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


kube_smoke = _load_smoke()


@pytest.fixture()
def docs() -> list[dict]:
    return kube_smoke.load_manifests(MANIFESTS)


def _doc(docs: list[dict], kind: str) -> dict:
    return next(d for d in docs if d["kind"] == kind)


def _pod(docs):
    return _doc(docs, "Deployment")["spec"]["template"]["spec"]


def _container(docs):
    return _pod(docs)["containers"][0]


def _env(docs, name, value):
    for item in _container(docs)["env"]:
        if item["name"] == name:
            item["value"] = value


def test_every_file_is_yaml_of_named_kubernetes_objects():
    files = sorted(MANIFESTS.glob("*.yaml"))
    assert {f.name for f in files} == {"deployment.yaml", "service.yaml", "pdb.yaml", "hpa.yaml"}
    for path in files:
        for doc in yaml.safe_load_all(path.read_text()):
            assert doc["apiVersion"] and doc["kind"] and doc["metadata"]["name"] == "trajpred", path


def test_committed_manifests_pass_every_check(docs):
    assert kube_smoke.manifest_problems(docs) == []


def test_the_probes_the_service_and_the_budgets_as_documented(docs):
    """The essentials spelled out, beside the generic checks."""
    container = _container(docs)
    assert container["livenessProbe"]["httpGet"]["path"] == "/healthz"
    assert container["readinessProbe"]["httpGet"]["path"] == "/readyz"
    security = container["securityContext"]
    assert security["readOnlyRootFilesystem"] is True and security["capabilities"]["drop"] == ["ALL"]
    assert _pod(docs)["securityContext"]["runAsNonRoot"] is True
    assert _pod(docs)["securityContext"]["runAsUser"] == 10001
    labels = _doc(docs, "Deployment")["spec"]["template"]["metadata"]["labels"]
    assert _doc(docs, "Service")["spec"]["selector"] == labels
    assert _doc(docs, "PodDisruptionBudget")["spec"]["selector"]["matchLabels"] == labels
    hpa = _doc(docs, "HorizontalPodAutoscaler")
    assert hpa["apiVersion"] == "autoscaling/v2" and hpa["spec"]["scaleTargetRef"]["name"] == "trajpred"


def test_the_manifests_say_streams_need_no_stickiness():
    for name in ("service.yaml", "deployment.yaml"):
        lines = [line.strip() for line in (MANIFESTS / name).read_text().splitlines()]
        comments = " ".join(" ".join(line.lstrip("#").split()) for line in lines if line.startswith("#"))
        assert "stateless" in comments, name
        assert "needs no session stickiness beyond that connection" in comments, name


def _set(path: tuple, value):
    """A mutation that sets a nested field of the Deployment's container (or deletes it: value None)."""

    def mutate(docs):
        node = _container(docs)
        for key in path[:-1]:
            node = node[key]
        if value is None:
            del node[path[-1]]
        else:
            node[path[-1]] = value

    return mutate


BROKEN = {
    "liveness on /readyz": (_set(("livenessProbe", "httpGet", "path"), "/readyz"), "livenessProbe checks"),
    "readiness on /healthz": (_set(("readinessProbe", "httpGet", "path"), "/healthz"), "readinessProbe checks"),
    "no readiness probe": (_set(("readinessProbe",), None), "no readinessProbe"),
    "no liveness probe": (_set(("livenessProbe",), None), "no livenessProbe"),
    "probe on an undeclared port": (_set(("livenessProbe", "httpGet", "port"), "web"), "livenessProbe port"),
    "writable root": (_set(("securityContext", "readOnlyRootFilesystem"), False), "readOnlyRootFilesystem"),
    "privilege escalation": (_set(("securityContext", "allowPrivilegeEscalation"), True), "allowPrivilegeEscalation"),
    "capabilities kept": (_set(("securityContext", "capabilities", "drop"), []), "drop ALL"),
    "capability added": (_set(("securityContext", "capabilities", "add"), ["NET_ADMIN"]), "capabilities are added"),
    "privileged": (_set(("securityContext", "privileged"), True), "privileged"),
    "no memory limit": (_set(("resources", "limits", "memory"), None), "memory limit"),
    "no cpu request": (_set(("resources", "requests", "cpu"), None), "cpu request"),
    "request over limit": (_set(("resources", "requests", "memory"), "1Gi"), "memory request exceeds"),
    "no /tmp": (_set(("volumeMounts",), [{"name": "metrics", "mountPath": "/run/trajpred/metrics"}]), "/tmp"),
    "not the trajpred image": (_set(("image",), "nginx:latest"), "not the image"),
    "processes not per CPU": (lambda d: _env(d, "TRAJPRED_PROCESSES", "4"), "TRAJPRED_PROCESSES=4"),
    "listening on loopback": (lambda d: _env(d, "TRAJPRED_HOST", "127.0.0.1"), "TRAJPRED_HOST"),
    "metrics dir not mounted": (lambda d: _env(d, "PROMETHEUS_MULTIPROC_DIR", "/var/metrics"), "PROMETHEUS_MULTIPROC"),
    "root user": (lambda d: _pod(d)["securityContext"].update(runAsUser=0), "runAsUser 0"),
    "user by name": (lambda d: _pod(d)["securityContext"].update(runAsUser="trajpred"), "numeric non-root"),
    "other uid than the image's": (lambda d: _pod(d)["securityContext"].update(runAsUser=1000), "image's USER"),
    "root allowed": (lambda d: _pod(d)["securityContext"].pop("runAsNonRoot"), "runAsNonRoot"),
    "no seccomp": (lambda d: _pod(d)["securityContext"].pop("seccompProfile"), "seccompProfile"),
    "service links": (lambda d: _pod(d).pop("enableServiceLinks"), "enableServiceLinks"),
    "token mounted": (lambda d: _pod(d).pop("automountServiceAccountToken"), "automountServiceAccountToken"),
    "emptyDir gone": (lambda d: _pod(d)["volumes"].pop(0), "does not declare"),
    "fixed replicas": (lambda d: _doc(d, "Deployment")["spec"].update(replicas=3), "replicas"),
    "selector off the pods": (
        lambda d: _doc(d, "Deployment")["spec"]["selector"]["matchLabels"].update(tier="x"),
        "Deployment's selector",
    ),
    "service selects nothing": (
        lambda d: _doc(d, "Service")["spec"]["selector"].update({"app.kubernetes.io/name": "other"}),
        "Service's selector",
    ),
    "service on another port": (
        lambda d: _doc(d, "Service")["spec"]["ports"][0].update(targetPort=9000),
        "targetPort 9000",
    ),
    "sticky service": (lambda d: _doc(d, "Service")["spec"].update(sessionAffinity="ClientIP"), "session affinity"),
    "pdb selects nothing": (
        lambda d: _doc(d, "PodDisruptionBudget")["spec"]["selector"].update(matchLabels={"app": "x"}),
        "PodDisruptionBudget's selector",
    ),
    "pdb with both bounds": (
        lambda d: _doc(d, "PodDisruptionBudget")["spec"].update(minAvailable=1),
        "exactly one of",
    ),
    "pdb blocking every eviction": (
        lambda d: (
            _doc(d, "PodDisruptionBudget")["spec"].update(minAvailable=2)
            or _doc(d, "PodDisruptionBudget")["spec"].pop("maxUnavailable")
        ),
        "leaves no pod evictable",
    ),
    "hpa on another deployment": (
        lambda d: _doc(d, "HorizontalPodAutoscaler")["spec"]["scaleTargetRef"].update(name="other"),
        "HorizontalPodAutoscaler scales",
    ),
    "hpa v1": (lambda d: _doc(d, "HorizontalPodAutoscaler").update(apiVersion="autoscaling/v1"), "autoscaling/v2"),
    "hpa of one replica": (
        lambda d: _doc(d, "HorizontalPodAutoscaler")["spec"].update(minReplicas=1),
        "want 2 <= min <= max",
    ),
    "hpa on memory": (
        lambda d: _doc(d, "HorizontalPodAutoscaler")["spec"]["metrics"][0]["resource"].update(name="memory"),
        "CPU utilisation",
    ),
    "no service": (lambda d: d.remove(_doc(d, "Service")), "expected one Service"),
    "no pdb": (lambda d: d.remove(_doc(d, "PodDisruptionBudget")), "expected one PodDisruptionBudget"),
}


@pytest.mark.parametrize("case", sorted(BROKEN))
def test_each_check_fails_on_its_broken_copy(docs, case):
    mutate, expected = BROKEN[case]
    broken = copy.deepcopy(docs)
    mutate(broken)
    problems = kube_smoke.manifest_problems(broken)
    assert any(expected in p for p in problems), problems


def test_quantities():
    assert kube_smoke.cpu_cores("2") == 2 and kube_smoke.cpu_cores("500m") == Decimal("0.5")
    assert kube_smoke.cpu_cores(1.5) == Decimal("1.5")
    assert kube_smoke.memory_bytes("512Mi") == 512 * 2**20 and kube_smoke.memory_bytes("1G") == 10**9
    assert kube_smoke.memory_bytes("1048576") == 2**20
    with pytest.raises(ValueError):
        kube_smoke.memory_bytes("lots")


def test_the_kube_play_variant_is_derived_without_touching_the_manifests(docs):
    before = copy.deepcopy(docs)
    variant = kube_smoke.kube_play_variant(docs, "trajpred:smoke", 18080, "trajpred-kube-smoke-1")
    assert docs == before  # the committed documents stay as they are
    assert variant["kind"] == "Deployment" and variant["metadata"]["name"] == "trajpred-kube-smoke-1"
    pod = variant["spec"]["template"]["spec"]
    container = pod["containers"][0]
    assert container["image"] == "trajpred:smoke"
    assert container["ports"] == [
        {"name": "http", "containerPort": 8000, "protocol": "TCP", "hostPort": 18080, "hostIP": "127.0.0.1"}
    ]
    # httpGet probes become one-line exec probes fetching the same path on the container's port.
    for probe, path in (("livenessProbe", "/healthz"), ("readinessProbe", "/readyz"), ("startupProbe", "/healthz")):
        assert "httpGet" not in container[probe]
        assert container[probe]["periodSeconds"] == _container(docs)[probe]["periodSeconds"]
        (line,) = container[probe]["exec"]["command"]
        argv = shlex.split(line)
        assert argv[:2] == ["python3", "-c"] and len(argv) == 3
        compile(argv[2], probe, "exec")
        assert f"'http://127.0.0.1:8000{path}'" in argv[2]
    # Volumes renamed after the pod, mounts following them; everything else as committed.
    assert [v["name"] for v in pod["volumes"]] == ["trajpred-kube-smoke-1-tmp", "trajpred-kube-smoke-1-metrics"]
    assert {m["name"] for m in container["volumeMounts"]} == {v["name"] for v in pod["volumes"]}
    assert container["securityContext"] == _container(docs)["securityContext"]
    assert container["resources"] == _container(docs)["resources"]
    assert container["env"] == _container(docs)["env"]
    assert pod["securityContext"] == _pod(docs)["securityContext"]


def test_kube_play_output_is_read():
    output = "Pod:\n" + "a" * 64 + "\nContainer:\n" + "b" * 64 + "\n\n"
    assert kube_smoke.played_ids(output) == {"Pod": ["a" * 64], "Container": ["b" * 64]}
